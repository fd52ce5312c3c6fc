"""Whole synthetic sequences: people, camera, per-frame detections and ground truth
(:func:`make_sequence`; the package docstring describes every field)."""
from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field

import numpy as np

from mfpm_ros.geometry import Camera
from mfpm_ros.geometry.rotations import about_axis, euler_to_matrix, matrix_to_axis_angle
from mfpm_ros.model.skeleton import JOINT_INDEX

from .actions import ACTION_SPECS, DEFAULT_SECONDS, SETTINGS, canonical_name
from .bodies import (_default_model, _dominant_joint_of_landmarks, _layout_names, _perturbed_model,
                     _regressor, random_adult_betas)
from .config import SceneConfig, SynthConfig
from .corruption import detect
from .motion import _path, action_pose

HEAD_JOINT = JOINT_INDEX["head"]


@dataclass
class PersonInfo:
    track_id: str
    betas: np.ndarray          # (10,)
    enter_s: float
    action: str
    body: str = "adult"        # proportions: the body's group (anny_bodies.GROUPS)


@dataclass
class SynthFrame:
    index: int
    stamp_ns: int
    track_ids: list[str]
    keypoints: np.ndarray          # (P,K,3)
    keypoints_clean: np.ndarray    # (P,K,3)
    joints3d: np.ndarray           # (P,25,3)
    smpl: np.ndarray               # (P,85)
    head_forward: np.ndarray       # (P,3)


@dataclass
class SynthSequence:
    name: str
    setting: str
    layout: str
    rate_hz: float
    seed: int
    camera: Camera
    fit_camera: Camera
    people: list[PersonInfo]
    frames: list[SynthFrame]
    faces: np.ndarray              # (F,3)
    _mesh: dict = field(default_factory=dict, repr=False)   # track_id -> (forward, params (T,...))
    # World (y up, ground y = 0) -> camera rotation (3,3) and the camera centre (3,) in it.
    camera_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    camera_centre: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def camera_height_m(self) -> float:
        """The camera's height above the ground."""
        return float(self.camera_centre[1])

    @property
    def camera_pitch_rad(self) -> float:
        """How far the optical axis points below the horizon (the camera has no roll)."""
        return float(np.arcsin(np.clip(-self.camera_rotation[2, 1], -1.0, 1.0)))

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    def vertices(self, i: int) -> list[np.ndarray]:
        """True meshes (V,3) of frame i in the camera frame, in that frame's people order.

        (In mismatch: the perturbed body's surface; the keypoint offsets are not in it.)
        """
        import torch
        out = []
        for tid in self.frames[i].track_ids:
            kf, smpl = self._mesh[tid]
            x = torch.as_tensor(smpl[i:i + 1], dtype=kf._shape_template.dtype)
            with torch.no_grad():
                v = kf.vertices(x[:, :10], x[:, 10:13], x[:, 13:82], x[:, 82:85])
            out.append(v[0].double().numpy())
        return out


def _camera_pose(rng: np.random.Generator, scene: SceneConfig, view_deg: float, centre: np.ndarray,
                 extent: float) -> tuple[np.ndarray, np.ndarray]:
    """World->camera rotation R (3,3) and camera centre c (3,) in the world (y up).

    The camera sits at azimuth view_deg from +z (the start facing direction) around ``centre``
    (x, z ground point), at a random height, looking at the centre at 0.95 m.
    """
    d = rng.uniform(*scene.distance_m) + extent
    h = rng.uniform(*scene.camera_height_m)
    a = np.radians(view_deg)
    c = np.array([centre[0] + d * np.sin(a), h, centre[1] + d * np.cos(a)])
    target = np.array([centre[0], 0.95, centre[1]])
    z = target - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])                     # image right (see module notes)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)                                   # image down
    return np.stack([x, y, z]), c


def _rng(seed: int, *stream) -> np.random.Generator:
    """Independent stream per (seed, purpose...): adding a person never changes another's draw."""
    words = [int(seed) & 0xFFFFFFFF]
    for s in stream:
        words.append(zlib.crc32(str(s).encode()) if not isinstance(s, (int, np.integer)) else int(s) & 0xFFFFFFFF)
    return np.random.default_rng(np.random.SeedSequence(words))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _person_motion(seq_name: str, action_name: str, person: int, t: np.ndarray, seed: int,
                   cfg: SynthConfig, enter_s: float, entry: np.ndarray | None,
                   final_heading: float, leave_s: float = 0.0, exit: np.ndarray | None = None):
    """Per-frame world motion of one person.

    Returns (euler (T,24,3) deg, heading (T,) deg, ground xz (T,2) m relative to its slot).
    ``entry`` (2,) xz start offset from the slot for a person who walks in (demo), else None;
    such a person ends up facing ``final_heading`` deg. ``exit`` (2,): the person stands facing
    ``final_heading`` until ``leave_s``, then turns and walks off to that offset (leave).
    """
    rng = _rng(seed, seq_name, person, "motion")
    action = ACTION_SPECS[action_name]
    if exit is not None:
        walk, _ = action_pose(ACTION_SPECS["Walking"], t, _rng(seed, seq_name, person, "walk"), cfg)
        stay, _ = action_pose(action, t, rng, cfg)
        w = _smoothstep((t - leave_s) / 1.0)
        euler = (1 - w)[:, None, None] * stay + w[:, None, None] * walk
        # From standing to a brisk walk (ease-in: 3 m in 2 s).
        u = np.clip((t - leave_s) / 2.0, 0.0, 1.0)
        pos = (u ** 2)[:, None] * exit[None]
        walk_heading = np.degrees(np.arctan2(exit[0], exit[1]))
        turn = (walk_heading - final_heading + 180.0) % 360.0 - 180.0
        return euler, final_heading + w * turn, pos
    if entry is None:
        euler, _ = action_pose(action, t, rng, cfg)
        heading, pos = _path(action, t, rng)
        heading = heading + (rng.uniform(-25, 25) if person > 0 else 0.0)
        return euler, heading, pos
    # Walk in along a straight line, then blend into the standing action and turn.
    walk, _ = action_pose(ACTION_SPECS["Walking"], t, _rng(seed, seq_name, person, "walk"), cfg)
    stay, _ = action_pose(action, t, rng, cfg)
    dur = 3.5
    w = _smoothstep((t - enter_s - dur + 0.5) / 1.0)
    euler = (1 - w)[:, None, None] * walk + w[:, None, None] * stay
    # Walk in at full speed and slow down to a stop (ease-out): the entrant crosses the image
    # border soon after entering the scene.
    u = np.clip((t - enter_s) / dur, 0.0, 1.0)
    pos = ((1 - u) ** 2)[:, None] * entry[None]
    walk_heading = np.degrees(np.arctan2(-entry[0], -entry[1]))
    turn = (final_heading - walk_heading + 180.0) % 360.0 - 180.0     # the short way round
    return euler, walk_heading + w * turn, pos


def make_sequence(name: str, *, people: int = 1, seconds: float | None = None,
                  rate_hz: float = 30.0, layout: str = "body25", seed: int = 0,
                  setting: str = "same-model", view_deg: float | None = None,
                  start_ns: int = 0, config: SynthConfig | None = None,
                  model=None, body: int | None = None) -> SynthSequence:
    """Generate one sequence (see the module docstring for every field)."""
    import torch
    from mfpm_ros.model.forward import KeypointForward

    name = canonical_name(name)
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting '{setting}'; choose from {', '.join(SETTINGS)}")
    if people < 1:
        raise ValueError("people must be at least 1")
    if rate_hz <= 0:
        raise ValueError("rate_hz must be positive")
    cfg = config or SynthConfig()
    scene = cfg.scene
    model = model if model is not None else _default_model()
    names = _layout_names(layout)
    seconds = DEFAULT_SECONDS[name] if seconds is None else float(seconds)
    n_frames = max(1, int(round(seconds * rate_hz)))
    t = np.arange(n_frames) / rate_hz
    leave = name == "leave"
    demo = name == "demo" or leave     # leave: the demo's scene, person 2 walking out instead
    mismatch = setting == "mismatch"
    bodies = None
    if setting == "proportions":
        from .anny_bodies import load as load_bodies
        bodies = load_bodies()
        if model.num_vertices != bodies.vertices.shape[1]:
            raise ValueError("the proportions setting's bodies are made for the open body model")
        if body is None:
            body = int(_rng(seed, name, "body").integers(len(bodies)))
    srng = _rng(seed, name, "scene")
    drawn_view = float(srng.uniform(0, 360))
    view_deg = drawn_view if view_deg is None else float(view_deg)
    focal_factor = srng.uniform(1 - cfg.mismatch.focal_error, 1 + cfg.mismatch.focal_error)

    # One forward for the landmark order the regressor columns use ([24 joints; landmarks]).
    kf_ref = KeypointForward(model)
    lm_names = tuple(kf_ref.landmark_names)
    reg = _regressor(model, layout)                       # (K, 24+L)
    reg25 = _regressor(model, "body25")                   # (25, 24+L)
    lm_joint = _dominant_joint_of_landmarks(model, lm_names)
    head_lm = np.isin(np.array(lm_names), ["nose", "left_eye", "right_eye", "left_ear", "right_ear"])

    # Camera: true intrinsics, and what the fitter is told.
    cam = Camera(scene.focal_px, scene.focal_px, scene.width / 2.0, scene.height / 2.0,
                        scene.width, scene.height)
    fit_cam = cam
    if mismatch:
        fit_cam = dataclasses.replace(cam, fx=cam.fx * focal_factor, fy=cam.fy * focal_factor)

    # Where people stand (world y up; person 1 starts facing +z at the origin's action centre).
    # Extra camera distance so that everyone stays in view: a walking loop reaches 1.8 m
    # from its centre, side-by-side loops are 3 m apart.
    if demo:
        extent = 1.8
    elif ACTION_SPECS[name].locomotion == "circle":
        extent = 1.8 + 1.6 * (people - 1)
    else:
        extent = 0.6 * (people - 1)
    R_cw, c_w = _camera_pose(srng, scene, view_deg, np.zeros(2), extent)
    across = R_cw[0][[0, 2]] / np.linalg.norm(R_cw[0][[0, 2]])       # image right, on the ground
    toward = -R_cw[2][[0, 2]] / np.linalg.norm(R_cw[2][[0, 2]])      # towards the camera
    slots, enters, entries, actions, exits = [], [], [], [], []
    for p in range(people):
        exits.append(None)
        if demo:
            actions.append("Walking" if p == 0 else "Chatting")
            if p == 0:
                slots.append(np.zeros(2)); enters.append(0.0); entries.append(None)
            elif leave:
                # People beside the loop from the start; each walks out of the right image
                # border, the first at 0.5 s, the others 1.5 s apart.
                slots.append((2.3 + 0.9 * (p - 1)) * across + 0.5 * toward)
                enters.append(0.0); entries.append(None)
                exits[p] = (0.5 + 1.5 * (p - 1), across * 3.0 + srng.normal(0, 0.2, 2))
            else:
                # Entrants stand to the right of the walking loop, walk in from outside the
                # right image border (truncated keypoints on the way in).
                slots.append((2.3 + 0.9 * (p - 1)) * across + 0.5 * toward)
                enters.append(4.0 + 2.0 * (p - 1))
                entries.append(across * 3.0 + srng.normal(0, 0.2, 2))
        else:
            actions.append(name)
            spacing = scene.person_spacing_m * (2.2 if ACTION_SPECS[name].locomotion == "circle" else 1.0)
            slots.append((p - (people - 1) / 2.0) * spacing * across)
            enters.append(0.0); entries.append(None)
    face_camera = float(np.degrees(np.arctan2(toward[0], toward[1])))

    people_info: list[PersonInfo] = []
    per_person = []
    dtype = model.v_template.dtype
    tb = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)
    for p in range(people):
        prng = _rng(seed, name, p, "shape")
        betas = random_adult_betas(model, prng, cfg)
        kind = "adult"
        if bodies is not None:
            k = (body + p) % len(bodies)
            betas, kind = bodies.betas[k].copy(), str(bodies.group[k])
        leave_s, exit_xz = exits[p] if exits[p] is not None else (0.0, None)
        euler, heading, pos = _person_motion(
            name, actions[p], p, t, seed, cfg, enters[p], entries[p],
            face_camera + _rng(seed, name, p, "face").uniform(-30, 30), leave_s, exit_xz)
        R_root = about_axis("y", np.radians(heading)) @ euler_to_matrix(euler[:, 0])  # heading, lean
        body_pose = matrix_to_axis_angle(euler_to_matrix(euler[:, 1:])).reshape(n_frames, 69)
        mrng = _rng(seed, name, p, "mismatch")
        pmodel = _perturbed_model(model, mrng, cfg.mismatch, betas) if mismatch else \
            bodies.model_for(model, k) if bodies is not None else model
        kf = KeypointForward(pmodel, landmark_names=lm_names) if pmodel is not model else kf_ref
        B = np.repeat(betas[None], n_frames, 0)
        with torch.no_grad():
            out = kf(tb(B), tb(matrix_to_axis_angle(R_root)), tb(body_pose), tb(np.zeros((n_frames, 3))))
        joints = out.joints.double().numpy()              # (T,24,3) world, before placement
        rots = out.rotations.double().numpy()             # (T,24,3,3)
        src = np.concatenate([joints, out.landmarks.double().numpy()], 1)   # (T,24+L,3)
        if mismatch:
            # Keypoints a few cm from where the model's regressor puts them, fixed in the frame
            # of the joint that carries them (a detector's "elbow" is not the model's elbow).
            src_joint = np.concatenate([np.arange(24), lm_joint])
            sd = np.where(np.concatenate([np.zeros(24, bool), head_lm]),
                          cfg.mismatch.head_offset_m, cfg.mismatch.keypoint_offset_m)
            off = mrng.normal(0.0, 1.0, (len(src_joint), 3)) * sd[:, None]
            src = src + np.einsum("tsij,sj->tsi", rots[:, src_joint], off)
        kp_w = np.einsum("ks,tsc->tkc", reg, src)         # (T,K,3) layout keypoints
        j25_w = np.einsum("ks,tsc->tkc", reg25, src)      # (T,25,3) BODY_25 truth
        # Feet on the ground (y = 0) every frame (ankles, toes, heels), then the path.
        ground = j25_w[:, [11, 14, 19, 20, 21, 22, 23, 24], 1].min(axis=1)
        shift_w = np.stack([slots[p][0] + pos[:, 0], -ground, slots[p][1] + pos[:, 1]], 1)
        world_to_cam = lambda x: np.einsum("ij,t...j->t...i", R_cw, x + shift_w[:, None] - c_w)
        # SMPL parameters in the camera frame. Posed points are R_root (x - J0) + J0 + transl
        # with J0 the root joint (fixed by rotation, = joints[:, 0] at transl 0); moving them to
        # the camera gives global_orient R_cw R_root and transl R_cw (J0 + shift - c) - J0.
        J0 = joints[:, 0]
        go_c = matrix_to_axis_angle(np.einsum("ij,tjk->tik", R_cw, R_root))
        transl_c = np.einsum("ij,tj->ti", R_cw, J0 + shift_w - c_w) - J0
        per_person.append(dict(
            kp_c=world_to_cam(kp_w), j25_c=world_to_cam(j25_w),
            smpl=np.concatenate([B, go_c, body_pose, transl_c], 1),
            head_fwd=np.einsum("ij,tj->ti", R_cw, rots[:, HEAD_JOINT, :, 2]),    # model +z
            head_left=np.einsum("ij,tj->ti", R_cw, rots[:, HEAD_JOINT, :, 0]),   # model +x
            kf=kf))
        people_info.append(PersonInfo(str(p + 1), betas, enters[p], actions[p], kind))

    # Per frame: project, decide self-occlusion, corrupt, keep the people a detector would see.
    frames = []
    K = len(names)
    for i in range(n_frames):
        tids, kps, kpc, j3, sm, hf = [], [], [], [], [], []
        for p, d in enumerate(per_person):
            if t[i] < enters[p] - 1e-9:
                continue
            # One stream per (frame, person): a frame's corruption never depends on who else
            # is in it or on how many frames the sequence has.
            prng = _rng(seed, name, "corruption", setting, layout, i, p)
            seen = detect(d["kp_c"][i], d["j25_c"][i][0], d["head_fwd"][i], d["head_left"][i],
                          cam, names, prng, cfg.corruption, scene.min_visible)
            if seen is None:
                continue
            det, clean = seen
            tids.append(people_info[p].track_id)
            kps.append(det); kpc.append(clean); j3.append(d["j25_c"][i]); sm.append(d["smpl"][i])
            hf.append(d["head_fwd"][i])
        frames.append(SynthFrame(
            index=i, stamp_ns=int(start_ns + round(i * 1e9 / rate_hz)), track_ids=tids,
            keypoints=np.array(kps, dtype=np.float64).reshape(-1, K, 3),
            keypoints_clean=np.array(kpc, dtype=np.float64).reshape(-1, K, 3),
            joints3d=np.array(j3, dtype=np.float64).reshape(-1, 25, 3),
            smpl=np.array(sm, dtype=np.float64).reshape(-1, 85),
            head_forward=np.array(hf, dtype=np.float64).reshape(-1, 3)))
    mesh = {pi.track_id: (d["kf"], d["smpl"]) for pi, d in zip(people_info, per_person)}
    return SynthSequence(name=name, setting=setting, layout=layout, rate_hz=float(rate_hz),
                         seed=int(seed), camera=cam, fit_camera=fit_cam, people=people_info,
                         frames=frames, faces=np.asarray(model.faces, dtype=np.int64), _mesh=mesh,
                         camera_rotation=R_cw, camera_centre=c_w)
