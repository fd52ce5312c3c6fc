"""Every weight, threshold and iteration count of the MFPM fitter, in one place.

Each default says where it comes from:
  [paper]   Zhang et al., "Three-dimensional Human Pose Reconstruction Based on Multifeature
            Point Matching", Laser & Optoelectronics Progress 59(16), 2022.
  [SMPLify] Bogo et al., "Keep it SMPL", ECCV 2016, and its public fit_3d.py; the same numbers
            are reused by SPIN's PyTorch re-implementation (Kolotouros et al., ICCV 2019).
  [measured] chosen here by measurement on synthetic fits of the default model (88 noisy
            frames of mfpm_ros.bench.synth, all 11 actions, random views; 30 Hz sequences for the
            warm-start values; the noise-free cases of test/test_fitting.py).
  [ours]    a choice made here by reasoning, not tuned; the comment says why.

Units and scale
---------------
All image-space energies are computed in **reference pixels**: image coordinates multiplied by
``reference_height_px / camera.height``. SMPLify's sigma (100 px) and its prior weights were tuned
on LSP images about 200-250 px tall, and SPIN reuses them unchanged on 224 px crops; measuring
residuals as if every image were ``reference_height_px`` = 224 px tall keeps that balance between
the data terms and the priors for any image size. Equivalently, in the camera's own pixels,
sigma scales as ``sigma_px * H / 224`` and every prior weight (an energy weight, i.e. the
squared residual weight) scales as ``(H / 224)**2`` relative to the data term.

The data terms are ``w * sigma**2 * rho(e)`` with ``rho(e) = e**2 / (sigma**2 + e**2)`` (the
paper's eq. 3-4). The ``sigma**2`` factor is SMPLify's ``GMOf`` (SPIN's ``gmof``): it makes the
term equal to the squared error for small errors, which is the scale the prior weights assume.
Prior weights follow SMPLify's chumpy convention: a weight multiplies a *residual*, so the
energy carries its square (SPIN writes ``pose_prior_weight ** 2``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass
class FitConfig:
    # --- which parts of the method run --------------------------------------------------------
    use_head_term: bool = True          # [paper] stage 4, E_H over the five head points
    use_orientation_term: bool = True   # [paper] stage 2, the E_o flip test for side-on bodies
    # SMPLify's own flip test (for the `smplify` baseline of the benchmark; only used when
    # use_orientation_term is False): try the 180-degree turn when the 2D shoulder distance alone
    # is small, fit both fully and keep the lower total energy [SMPLify fit_3d.py
    # `try_both_orient`].
    smplify_flip_test: bool = False
    # 'lm' (Levenberg-Marquardt, solver.py) | 'lbfgs' (strong Wolfe) | 'adam' [measured on 88
    # noisy synthetic frames: LM 79 mm PA-MPJPE in ~0.1 s per person; L-BFGS with 3x the
    # iteration budget 95 mm in about twice the time]
    optimizer: str = "lm"
    # LM's Jacobian: 'exact' (closed-form chain derivatives, KeypointForward.jacobian, and each
    # term's own derivative) or 'finite_difference' (forward differences of one batched
    # evaluation of all n + 1 perturbed parameter vectors). The fits are the same (every
    # method, setting and action of mfpm_bench --quick within 0.0002 mm PA-MPJPE); exact costs
    # the same for one person's cold fit, a third less warm, and half for ten people cold
    # [measured on 2 shared cores, see the README's speed section].
    jacobian: str = "exact"
    # torch intra-op threads (torch.set_num_threads, a process-wide setting) that Fitter.fit
    # sets when it differs, and leaves set; None leaves torch's setting alone. Every op here is
    # tiny, so more threads only add synchronisation, and idle OpenMP workers spinning between
    # fits compete with the fit itself on a 2-core machine: one person, 2 cores with other work
    # running, cold/warm p50: 1 thread 88/19 ms; 2 threads 750/88 ms; switching to 1 for each
    # fit and back to 2 after it 280/37 ms [measured]. One thread also leaves a core to DDS.
    threads: int | None = 1

    # --- scale --------------------------------------------------------------------------------
    # [SMPLify/SPIN] see module docstring; 500, 1000 and 2000 (data relatively stronger) were
    # no better on noisy synthetic frames and worse on the noise-free front view [measured]
    reference_height_px: float = 224.0
    sigma_px: float = 100.0             # [paper] eq. 4, Geman-McClure sigma, reference pixels

    # --- keypoint validity --------------------------------------------------------------------
    # Points at or below this confidence are ignored. OpenPose's own display threshold
    # (--render_threshold) is 0.05; a detector's "not found" is 0.
    min_confidence: float = 0.05
    min_torso_points: int = 3           # of the 4 torso points (shoulders, hips), with at least
                                        # one shoulder and one hip [ours: 3 points fix the 6-DOF
                                        # torso pose with the depth prior; 2 leave it free]
    min_torso_px: float = 1.0           # 2D torso height below this (px) is degenerate [ours]

    # --- where a cold fit starts (fitting/init.py) ------------------------------------------------
    # 'lifter': the learned lifter's pose, shape and facing hypotheses (mfpm_ros.lifter, the role
    # HMR plays in the paper), placed by least squares on the keypoints; 'torso': the relaxed
    # neutral pose placed and turned by the torso's closed form (stage 1 below) [paper: HMR]
    init: str = "lifter"
    # From the lifter the body stage runs SMPLify's last annealing step only, three iterations,
    # and the head stage only its refinement of everything with E_B + E_H, one iteration: the
    # pose is already bent (the strongly weighted first steps would pull it back to standing)
    # and a start this close needs few steps [measured on quick-benchmark frames of seeds 1
    # and 2 with the real-motion frames from the TRAIN subjects, PA-MPJPE same-model /
    # mismatch / proportions / real motion: with the two last steps (3, 6) iterations and the
    # head stage's 6 + 3, 63.0 / 71.4 / 65.3 / 59.3 and 60.5 / 70.2 / 64.1 / 61.7 mm; this,
    # 64.1 / 71.7 / 63.8 / 57.5 and 61.1 / 69.3 / 63.9 / 59.7, a quarter of the iterations;
    # two body iterations flip 1 % of the mismatch frames; the 57.4 weight alone 80 / 84 / 78 /
    # 69 mm]
    lifter_pose_prior_weights: tuple[float, ...] = (4.78,)
    lifter_shape_prior_weights: tuple[float, ...] = (5.0,)
    lifter_body_iterations: tuple[int, ...] = (3,)
    lifter_head_iterations: int = 0
    lifter_head_refine_iterations: int = 1
    # ... with a pull towards the lifted pose and shape (residual weight per radian / per unit
    # beta, the form of the tracker's temporal term): the keypoints alone cannot tell a limb's
    # depth, the lifter's answer to that is the better guess [measured]
    lifter_anchor_pose_weight: float = 10.0
    lifter_anchor_shape_weight: float = 20.0
    # the same pull in the head stage too, at this fraction of the residual weights above (0:
    # none): without it the head stage's refinement of the whole body walks away from the
    # lifted start, at full weight it holds wrong lifted limbs. Cold fits are better with 0.45,
    # tracks are not, so 0 [measured 2026-12-22, quick benchmark frames of seeds 1 and 2, the
    # real-motion frames from the *train* subjects, mfpm PA-MPJPE same-model / mismatch /
    # proportions / real motion: 0: 64.12 / 71.69 / 63.80 / 57.46 and 61.14 / 69.34 / 63.86 /
    # 59.67 mm; 0.3: 63.45 / 70.22 / 63.62 / 56.54 and 60.48 / 68.69 / 62.66 / 57.63; 0.45:
    # 63.70 / 70.27 / 63.84 / 55.03 and 61.07 / 69.01 / 62.61 / 56.14, the head error lower in
    # every setting; 1.0 on seed 1: 65.54 / 72.79 / 65.85 / 52.70, and a noise-free frontal
    # straight pose 5 -> 31 mm (the bent lifted legs stay bent). The full benchmark (seed 0,
    # test subjects) with 0.45: mfpm 58.01 -> 58.26 / 62.92 -> 62.81 / 61.96 -> 61.25 / 63.78 ->
    # 61.13 mm, but mfpm_tracking 55.44 -> 55.81 / 60.04 -> 59.20 / 59.47 -> 60.11 / 61.32 ->
    # 62.15 (real-motion walking 70.7 -> 74.3): the README's *Learned initial pose*]
    lifter_anchor_head_scale: float = 0.0
    # the orientation test (E_o, side-on people) after this many body steps: the lifted limbs are
    # already posed, as HMR's are in the paper [measured]
    lifter_flip_test_after_steps: int = 0
    # a second candidate also for people the lifter itself is unsure about: its two facing
    # hypotheses both below this probability [ours]
    lifter_unsure_probability: float = 0.8
    # torso-stage iterations from the lifted start (the least-squares placement already fits
    # the translation to all keypoints) [measured]
    lifter_torso_iterations: int = 0

    # --- stage 1: torso init ------------------------------------------------------------------
    torso_iterations: int = 8           # [measured] LM converges in 3-6 on clean input
    # Depth regulariser towards the similar-triangles estimate f * H_3d / H_2d; SMPLify's camera
    # init uses weight 1e2 on the squared depth difference ("depth_loss_weight" in SPIN). Here it
    # is on the *relative* difference (scale-free), in residual units.
    torso_depth_weight: float = 10.0    # [ours, after SMPLify]: 10 % off costs 1 ref px^2

    # --- stage 2: orientation (flip) test -------------------------------------------------------
    # A body is side-on when both the 2D shoulder width and the 2D hip width, divided by the 2D
    # torso height, are below this fraction of the model's frontal width/height ratios: 0.6 is
    # |cos(yaw)| < 0.6, i.e. within about 37 degrees of a profile view [ours; the paper gives no
    # value: a wider band costs only a second candidate in the batch].
    side_on_ratio: float = 0.6
    # The two candidate orientations are both carried through this many body-stage annealing
    # steps before E_o (wrists, ankles) is compared. The paper compares on its HMR-initialised
    # posed model; ours starts from the rest pose, whose wrists and ankles project almost
    # identically for a body and its 180-degree turn, so the limbs must first bend. Batching two
    # candidates costs almost nothing [measured].
    flip_test_after_steps: int = 4
    # The torso's 2D shape gives the size of the body's turn about its vertical axis but not
    # its sign (a body turned +a or -a projects alike: the depth-reflection ambiguity). Both
    # signs are fitted when the turn is at least this far from a frontal or back view (closer,
    # the two nearly coincide), and the lower total energy after stage 3 is kept; for side-on
    # bodies the paper's flip test (E_o) decides instead [measured: a gradient fit of the torso
    # from a frontal start cannot turn the body, cos(yaw) has no slope at yaw = 0].
    yaw_sign_min_deg: float = 20.0
    # The torso's 2D widths give the turn only for a body of the mean proportions: shoulders
    # 25 % narrow for the torso read as a 41-degree turn from the front. The cold fit can also
    # try the turns the same torso gives on a body this many times as wide (both signs when off
    # axis) and keep the lowest total energy after stage 3 (shape free there). Off by default
    # [measured: with the shape prior below, stage 3 turns such bodies back by itself; (0.75,
    # 1.25) changed mfpm's PA-MPJPE by +0.1 to +0.2 mm on a 35-frame sample of each benchmark
    # setting for 25 % more cold-fit time; (0.75,) left the 88-frame comparison below unchanged
    # to 0.1 mm for 8-15 % more, and cost +0.7 mm on exact keypoints of three of Anny's
    # narrow-shouldered adults].
    cold_width_factors: tuple[float, ...] = ()
    # a turn within this many degrees of one already tried is not tried again [ours]
    cold_yaw_merge_deg: float = 12.0
    # Before E_o decides a side-on body's 180-degree turn, the side-on test is redone with the
    # widths of the shape stage 3 fitted instead of the mean model's; a body that is not side-on
    # for its own proportions is decided by the total energy like any other [ours; inside the
    # 88-frame comparison below, not measured alone].
    side_on_fitted_shape: bool = True

    # --- stage 3: body, SMPLify's annealing ------------------------------------------------------
    # [SMPLify] fit_3d.py: opt_weights = zip([4.04e2, 4.04e2, 57.4, 4.78], [1e2, 5e1, 1e1, .5e1]);
    # used with the ranges prior and with a user's gmm_08.pkl
    pose_prior_weights: tuple[float, ...] = (404.0, 404.0, 57.4, 4.78)
    # the same annealing steps with the shipped open prior (pose_prior='open'; None = SMPLify's
    # pose_prior_weights; see for_prior). [measured: 0.3 x SMPLify's. The open mixture is much
    # tighter than the ranges prior around the poses it has seen, so SMPLify's weights hold the
    # body near those poses against the data. Benchmark, mfpm, 8 frames per group/action, an
    # 8-component prior without variance floor, PA-MPJPE mm real-motion / same-model / mismatch:
    # x1 82.0 / 87.4 / 93.6 (flips 3.6 %), x0.3 80.5 /
    # 75.5 / 83.7, x0.1 84.5 / 76.0 / 84.1; with the feet out of the mixture x0.3 81.0 / 74.7 /
    # 80.4 (flips 0 %), x1 81.5 / 82.7 / 87.3; the ranges prior 97.2 / 67.4 / 79.7]
    open_prior_weights: tuple[float, ...] | None = (121.2, 121.2, 17.22, 1.434)
    shape_prior_weights: tuple[float, ...] = (100.0, 50.0, 10.0, 5.0)
    # A model whose file carries its shape population (the open model) gets E_beta from it
    # (priors.population_prior): each age band's covariance widened by ``shape_prior_floor_sd``
    # per beta (Anny's sampler leaves some directions almost flat, sd down to 0.03; real people
    # and detectors do not), the whole term times ``shape_prior_strength``. [measured: at
    # SMPLify's weights the prior held the shape at the mean (a body with 25 % narrow shoulders
    # was fitted as the mean body turned 25 degrees); floor 1 and a tenth lowered mfpm's cold
    # PA-MPJPE on all three benchmark settings (88 frames each, 11 actions x 8 views: same-model
    # 72.8 -> 70.3, mismatch 81.4 -> 78.0, proportions 73.1 -> 71.6 mm, its flips 1 -> 0 of 88;
    # a 35-frame sample at a thirtieth: worse than a tenth on all three)]. SMPL files
    # (no population: the unit Gaussian) keep SMPLify's weights.
    shape_prior_strength: float = 0.1
    shape_prior_floor_sd: float = 1.0
    # [SMPLify] the angle prior weight is 0.317 * the pose prior weight of the stage
    angle_prior_factor: float = 0.317
    # LM iterations per annealing step [measured on noisy synthetic frames: (4,4,4,8) 82.1,
    # (2,2,4,8) 79.7, (2,2,3,6) 79.1 mm PA-MPJPE: the strongly regularised first steps only
    # need to place the body; more iterations there hold it closer to the neutral pose]
    body_iterations: tuple[int, ...] = (2, 2, 3, 6)
    # [SMPLify] sph_coll weight 1e3 (on its Gaussian overlap); here on sphere overlap in metres
    interpenetration_weight: float = 1000.0
    use_interpenetration: bool = True

    # --- built-in pose prior (used when no GMM file is given) ------------------------------------
    # Residual = pose weight * sqrt(0.5) * (theta - neutral) / sigma per pose component: the
    # "weak pull to neutral" (a relaxed standing pose, priors.NEUTRAL_POSE_DEG), in the form of
    # SMPLify's 0.5 * Mahalanobis energy so the annealed weights mean the same. sigma is
    # neutral_sigma_range_fraction of the component's anatomical range (so the spine, with a
    # small range, is stiff and the hips and shoulders are loose); with the final weight 4.78 a
    # hip 30 degrees off neutral costs about as much as a 1-reference-pixel error at 4
    # keypoints. 0.4 measured on synthetic fits: 0.15 / 0.25 / 0.4 / 0.75 gave PA-MPJPE 94 / 90
    # / 84 / 83 mm on noisy frames and 0.4 keeps the noise-free front-view fit at ~10 mm (0.75:
    # worse, the depth of the pelvis drifts). neutral_sigma_rad (one width for all) is used
    # when the fraction is 0.
    neutral_sigma_range_fraction: float = 0.4
    # The pull is Geman-McClure-shaped in units of sigma, saturating beyond ~robust sigmas, so
    # a pose far from standing (a squat) is not pulled back ever harder: PA-MPJPE 84 -> 82 mm
    # on the noisy synthetic frames, noise-free fits unchanged [measured]. 0 = quadratic.
    neutral_robust: float = 1.0
    neutral_sigma_rad: float = 1.0
    # Range limits (anatomical ranges, see priors.py): with LM they are hard bounds (every
    # iterate is projected into the box, see solver.py); for L-BFGS/Adam a penalty with this
    # constant residual weight per radian of violation, not annealed: limits, not a preference.
    range_weight: float = 300.0

    # --- stage 4: head ----------------------------------------------------------------------------
    head_weight: float = 1.0            # [paper] gamma_j = head_weight * confidence_j (eq. 5)
    head_iterations: int = 6            # [ours] neck + head only (6 parameters)
    # then this many iterations of everything with E_B + E_H (0 = neck and head only) [measured:
    # PA-MPJPE 79.1 -> 77.1 mm, head direction error 16.7 -> 15.4 deg; the same 3 extra final
    # iterations without E_H change nothing (80.2 -> 80.1 mm)]
    head_refine_iterations: int = 3

    # --- LM details ---------------------------------------------------------------------------------
    lm_initial_damping: float = 1e-3    # Marquardt's lambda on diag(J^T J) [ours: the usual
                                        # start (Nielsen 1999); it adapts per person]
    lm_rel_tol: float = 1e-5            # stop a person when the cost falls by less than this
    # Trust region of one LM step: no rotation component changes by more than this (rad), no
    # beta by more than lm_max_step_beta; the range limits and the interpenetration term are
    # flat inside and steep outside, and an unbounded Gauss-Newton step through them is mostly
    # rejected [measured: fewer rejected steps, same optimum].
    lm_max_step_rad: float = 0.5
    lm_max_step_beta: float = 1.0
    lbfgs_iterations_factor: int = 3    # when optimizer='lbfgs': max_iter = factor * LM budget
    adam_lr: float = 0.02               # when optimizer='adam' (per-step budget x 10)

    # --- warm start (tracking) ----------------------------------------------------------------------
    # final stage (body + head) iterations from the track's predicted pose [measured on 22
    # 2-second 30 Hz clips: 3 -> 2 costs 0.1 mm PA-MPJPE with the constant-velocity start;
    # 2 -> 1 on the quick benchmark's tracking (seed 1): same-model 60.9 -> 60.5, mismatch
    # 69.4 -> 69.7, real motion 62.0 -> 62.3 mm, and a warm fit takes one Jacobian instead of
    # two (p50 24-35 -> 12-16 ms, one thread)]
    warm_iterations: int = 1
    # Temporal smoothness: residual weight per radian of frame-to-frame change of the pose and
    # the global orientation, per unit of beta, per metre of translation. [measured on 30 Hz
    # synthetic sequences: pose/transl weight 20 -> 5 lowered the tracked PA-MPJPE from 65 to
    # 59 mm: a stiffer term makes the warm fit lag behind the motion]
    temporal_pose_weight: float = 5.0
    temporal_shape_weight: float = 50.0  # a person's shape does not change
    temporal_transl_weight: float = 5.0
    # A warm fit's body joint rotations pulled towards this frame's lifted pose (init 'lifter'),
    # at this fraction of the cold fit's lifter_anchor_pose_weight (0: no lift in warm fits).
    # Without it a track keeps a limb depth the 2D cannot tell once it has taken it, and drifts
    # from the poses the lifter knows: tracked running lost to cold fits in every setting, its
    # legs by 12-15 mm. The orientation, shape and translation are not pulled (the track's own
    # are better than one frame's lift). It costs a lift per frame, batched over the frame's
    # warm people (paired: +4.2 ms a warm frame for one person, +9.5 ms for ten). [measured
    # 2026-12-22, full-size benchmark frames of seed 1 (the real-motion frames from the *train*
    # subjects), mfpm_tracking PA-MPJPE same-model / mismatch / proportions / real motion
    # (ranges prior), actions and groups lost to cold fits in brackets: 0: 58.31 / 66.00 /
    # 59.90 / 64.16 (74.40) mm [3/5/5/3 (5)]; 0.2: 57.05 / 64.75 / 58.48 / 62.68 (69.53)
    # [1/3/2/1 (3)]; 0.3: 56.63 / 65.03 / 57.62 / 60.98 (66.76) [1/3/1/1 (1)]; 0.5: 58.27 /
    # 64.79 / 58.20 / 59.45 (63.69) [1/2/2/0 (0)]. README, *Results*]
    warm_lifter_pull: float = 0.3
    # Cold fallback when the warm fit's mean reprojection error exceeds this fraction of the
    # 2D torso height: the track has lost its person [measured: 0.12 fired on every frame of
    # people 30 px tall, whose detector noise alone is ~0.1 torso; subtler drift is the energy
    # test's below].
    warm_fallback_rel_error: float = 0.5
    # ... or when its joint energy per keypoint exceeds ratio x that of the track's last cold
    # fit + floor (reference px^2): a warm start can slide into a worse basin whose 2D error
    # is still small; the cold refit is kept only if its energy is clearly lower [measured: on
    # 30 Hz synthetic sequences the warm fits of a bent-over person drifted to twice the cold
    # energy. Tracked PA-MPJPE over 11 sequences: 55.5 mm with ratio 1.5 / floor 1, 69 mm with
    # 2 / 2 (a bent-over person's track drifts to 200 mm), 67.5 mm without the test. Since the
    # lifter's start and the two-frame rule (2026-12-17, train-subject frames, benchmark seed 1,
    # 6 clips x 6 frames per action): ratio 2 / floor 1 against 1.5 / floor 1 tracked
    # same-model / mismatch / proportions / real motion 56.6 / 63.6 / 56.2 / 61.3 mm against
    # 56.9 / 63.4 / 56.0 / 61.2 with 2.0 / 1.4 / 0.9 / 1.9 % of frames refitted cold against
    # 3.3 / 2.9 / 2.4 / 3.3 %; seed 0 (4 x 2) equal or better in all four; ratio 3 lost 0.8 mm
    # on mismatch].
    warm_fallback_energy_ratio: float = 2.0
    warm_fallback_energy_floor: float = 1.0
    warm_replace_ratio: float = 0.7      # cold replaces warm if its energy is below this x warm

    def __post_init__(self) -> None:
        if len(self.pose_prior_weights) != len(self.shape_prior_weights) or \
                len(self.pose_prior_weights) != len(self.body_iterations):
            raise ValueError("pose_prior_weights, shape_prior_weights and body_iterations must "
                             "have one entry per annealing step")
        if not self.shape_prior_strength > 0 or not self.shape_prior_floor_sd >= 0:
            raise ValueError("shape_prior_strength must be > 0 and shape_prior_floor_sd >= 0")
        if len(self.lifter_pose_prior_weights) != len(self.lifter_shape_prior_weights) or \
                len(self.lifter_pose_prior_weights) != len(self.lifter_body_iterations):
            raise ValueError("lifter_pose_prior_weights, lifter_shape_prior_weights and "
                             "lifter_body_iterations must have one entry per annealing step")
        from .init import INIT_CHOICES
        if self.init not in INIT_CHOICES:
            raise ValueError(f"init must be one of {', '.join(INIT_CHOICES)}, not {self.init!r}")
        if self.jacobian not in ("exact", "finite_difference"):
            raise ValueError(f"jacobian must be 'exact' or 'finite_difference', not {self.jacobian!r}")
        if min(self.head_iterations, self.head_refine_iterations, self.lifter_head_iterations,
               self.lifter_head_refine_iterations) < 0:
            raise ValueError("head iteration counts must be >= 0")
        for name in ("lifter_anchor_head_scale", "warm_lifter_pull"):     # fractions of a pull
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0, not {value!r}")
        if self.optimizer not in ("lm", "lbfgs", "adam"):
            raise ValueError(f"optimizer must be 'lm', 'lbfgs' or 'adam', not {self.optimizer!r}")
        self.pose_prior_weights = tuple(float(w) for w in self.pose_prior_weights)
        if self.open_prior_weights is not None:
            if len(self.open_prior_weights) != len(self.pose_prior_weights):
                raise ValueError("open_prior_weights must have one entry per annealing step")
            self.open_prior_weights = tuple(float(w) for w in self.open_prior_weights)
        self.shape_prior_weights = tuple(float(w) for w in self.shape_prior_weights)
        self.body_iterations = tuple(int(n) for n in self.body_iterations)
        self.lifter_pose_prior_weights = tuple(float(w) for w in self.lifter_pose_prior_weights)
        self.lifter_shape_prior_weights = tuple(float(w) for w in self.lifter_shape_prior_weights)
        self.lifter_body_iterations = tuple(int(n) for n in self.lifter_body_iterations)

    # --- presets for the benchmark's methods ----------------------------------------------------------
    @classmethod
    def smplify(cls, **overrides) -> "FitConfig":
        """SMPLify's method: data term and priors only, its shoulder-distance flip test."""
        return cls(**{"use_head_term": False, "use_orientation_term": False,
                      "smplify_flip_test": True, **overrides})

    @classmethod
    def lifter_only(cls, **overrides) -> "FitConfig":
        """No optimisation: the lifter's most likely pose placed by least squares, through the
        same path as a cold fit's start (the benchmark's ``lifter_only``)."""
        return cls(**{"init": "lifter", "lifter_pose_prior_weights": (),
                      "lifter_shape_prior_weights": (), "lifter_body_iterations": (),
                      "use_head_term": False, "use_orientation_term": False, **overrides})

    @classmethod
    def mfpm_no_head(cls, **overrides) -> "FitConfig":
        return cls(**{"use_head_term": False, **overrides})

    @classmethod
    def mean_proportions(cls, **overrides) -> "FitConfig":
        """The cold start before bodies of other proportions were handled: the turn from the
        mean model's widths alone, the side-on test against them, SMPLify's shape prior
        strength on the population's bands as they are."""
        return cls(**{"cold_width_factors": (), "side_on_fitted_shape": False,
                      "shape_prior_floor_sd": 0.0, "shape_prior_strength": 1.0, **overrides})

    def for_prior(self, pose_prior: str) -> "FitConfig":
        """This configuration with the annealed pose prior weights of ``pose_prior`` ('open',
        'ranges', or 'gmm' for a user's file) as ``pose_prior_weights``."""
        if pose_prior == "open" and self.open_prior_weights is not None \
                and self.open_prior_weights != self.pose_prior_weights:
            return dataclasses.replace(self, pose_prior_weights=self.open_prior_weights)
        return self

    def replace(self, **changes) -> "FitConfig":
        return dataclasses.replace(self, **changes)


@dataclass
class TrackerConfig:
    max_age_s: float = 1.0           # a track not seen for this long is dropped [measured]
    # A stamp more than this after the previous frame is a jump (bag loop, sim time): reset.
    max_stamp_jump_s: float = 2.0
    # Nearest-keypoint association: mean 2D distance over shared points, divided by the
    # track's 2D torso height, must be below this to continue a track [measured].
    association_max_rel_dist: float = 0.5
    warm_start: bool = True
    # A warm fit starts from the track's last fit moved on at its last velocity (rotations
    # composed, translation linear), scaled by this gain (0 = start from the last fit); the
    # temporal term then pulls towards that prediction [measured: see the README's benchmark;
    # 2026-12-17, full benchmark: 0.25 tracked better on seed 1 in all four settings (by 0.3-1.4
    # mm) but on seed 0 lost 0.9 mm on real motion, so 0.5 stays].
    velocity_gain: float = 0.5
    # Cold fits of a tracked person. A warm fit is refitted cold when doubtful (Fitter's test:
    # joint energy per keypoint above FitConfig.warm_fallback_energy_ratio x the track's usual
    # level + floor) on two frames in a row (one frame's detector glitch, a left/right swap or
    # an outlier, is not worth a cold fit, and the cold fit would see the same glitch), or lost
    # (always, the fitter's own test). The usual level is a running mean of the track's
    # non-doubtful per-keypoint energies with this weight for the newest (a first cold fit that
    # went wrong does not set the level for the whole track).
    reference_rate: float = 0.2
    # A check every `cold_check_every` frames of a track: a cold fit as well, kept when clearly
    # better (a track stuck in a wrong minimum, e.g. a mirrored pose, shows no doubt in its own
    # energy). [measured: see the README's benchmark]
    cold_check_every: int = 45
    max_tracks: int = 64


__all__ = ["FitConfig", "TrackerConfig"]
