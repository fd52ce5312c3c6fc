"""Many bags through `mfpm_replay`: inputs to jobs, a process pool or Ray, one progress bar, a
summary table.

    inputs (files, directories, globs) -> jobs (input, output at the same relative path)
        -> skip those whose complete output exists -> workers (each replays whole bags with
        replay.replay, the one-bag unit, loading the model once) -> BagResults -> table / JSON

A failure stays with its bag: a bag that cannot be read, or whose worker dies, is reported
with the reason and the others go on. Outputs appear only complete (replay writes to a
temporary file renamed at the end); on Ctrl-C or SIGTERM the workers are stopped, their
temporary files removed, and nothing partial is left.
"""
from __future__ import annotations

import glob
import json
import os
import queue
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable

from mfpm_ros.bags.mcap_io import BagError, open_bag

PROG = "mfpm_replay"
# Progress counts go to the parent at most this often (a queue message or a Ray call each).
PROGRESS_PERIOD_S = 0.25
# How long stopped workers get to delete their temporary files before they are killed.
STOP_GRACE_S = 10.0


def is_glob(text: str) -> bool:
    return glob.has_magic(text)


def _say(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- inputs -> jobs

@dataclass(frozen=True)
class Job:
    index: int
    input: str
    output: str
    name: str            # the path relative to its directory or glob: the table's "bag"


def _glob_base(pattern: str) -> Path:
    """The leading directories of a glob pattern that hold no wildcard."""
    parts = []
    for part in Path(pattern).parts[:-1]:
        if is_glob(part):
            break
        parts.append(part)
    return Path(*parts) if parts else Path(".")


def _inside(path: Path, directory: Path) -> bool:
    try:
        path.resolve().relative_to(directory.resolve())
        return True
    except ValueError:
        return False


def expand_inputs(items: Iterable[str], output_dir: Path) -> list[tuple[Path, Path]]:
    """(input file, output path relative to output_dir) for every input. A directory gives
    every *.mcap under it (recursively), a glob its matches, both relative to themselves; a
    file its own name. Files under output_dir are never inputs (a rerun would replay its own
    outputs). Raises ValueError for an empty selection or two inputs with one output name."""
    found: list[tuple[Path, Path]] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            base, files = path, sorted(path.rglob("*.mcap"))
            what = f"directory {item}"
        elif is_glob(item) and not path.exists():
            base = _glob_base(item)
            files = sorted(Path(f) for f in glob.glob(item, recursive=True) if Path(f).is_file())
            what = f"pattern {item}"
        else:   # a file, or a name that does not exist: its replay says so
            base, files, what = path.parent, [path], ""
        files = [f for f in files if not _inside(f, output_dir)]
        if what and not files:
            raise ValueError(f"{what} holds no .mcap file")
        found += [(f, f.relative_to(base)) for f in files]
    seen_inputs: set[Path] = set()
    by_output: dict[Path, Path] = {}
    unique = []
    for source, relative in found:
        if source.resolve() in seen_inputs:
            continue
        seen_inputs.add(source.resolve())
        if relative in by_output:
            raise ValueError(f"{by_output[relative]} and {source} would both be written to "
                             f"{output_dir / relative}; replay them in separate runs")
        by_output[relative] = source
        unique.append((source, relative))
    return unique


def make_jobs(items: Iterable[str], output_dir: str | os.PathLike) -> list[Job]:
    out = Path(output_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"-o {out}: with more than one input the output must be a directory")
    return [Job(i, str(source), str(out / relative), str(relative))
            for i, (source, relative) in enumerate(expand_inputs(items, out))]


def complete_output(path: str) -> bool:
    """Whether `path` holds a finished bag (writes are atomic, so any finished file is whole;
    a corrupt one is redone)."""
    try:
        open_bag(path)
        return True
    except BagError:
        return False


# --------------------------------------------------------------------------- results

@dataclass
class BagResult:
    bag: str
    input: str
    output: str
    result: str = "ok"            # ok | skipped | failed
    reason: str = ""
    frames: int = 0
    people: int = 0
    fits: int = 0
    wall_s: float = 0.0

    @property
    def fitted_pct(self) -> float | None:
        return 100.0 * self.fits / self.people if self.people else None

    @property
    def fps(self) -> float | None:
        return self.frames / self.wall_s if self.wall_s > 0 else None

    @classmethod
    def from_summary(cls, name: str, source: str, summary) -> "BagResult":
        return cls(bag=name, input=source, output=summary.output, frames=summary.frames,
                   people=summary.people, fits=summary.fits, wall_s=summary.wall_s)

    def to_json(self) -> dict:
        out = asdict(self)
        out["fitted_pct"] = None if self.fitted_pct is None else round(self.fitted_pct, 2)
        out["frames_per_s"] = None if self.fps is None else round(self.fps, 3)
        out["wall_s"] = round(self.wall_s, 3)
        return out


def table(results: list[BagResult], wall_s: float, workers: int, engine: str) -> str:
    def cell(value, fmt):
        return "-" if value is None else format(value, fmt)

    rows = [("bag", "frames", "people", "fitted %", "frames/s", "result")]
    for r in results:
        result = r.result + (f": {r.reason}" if r.reason else "")
        rows.append((r.bag, str(r.frames), str(r.people) if r.result != "skipped" else "-",
                     cell(r.fitted_pct, ".1f"), cell(r.fps, ".1f"), result))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = ["  ".join([row[0].ljust(widths[0])] + [c.rjust(w) for c, w in
                                                    zip(row[1:5], widths[1:])] + [row[5]])
             for row in rows]
    frames = sum(r.frames for r in results if r.result == "ok")
    counts = {k: sum(r.result == k for r in results) for k in ("ok", "skipped", "failed")}
    lines.append(f"{len(results)} bags: {counts['ok']} replayed, {counts['skipped']} skipped "
                 f"(output exists), {counts['failed']} failed; {frames} frames in {wall_s:.1f} s "
                 f"({frames / wall_s if wall_s > 0 else 0.0:.1f} frames/s) on {workers} "
                 f"{engine} worker{'s' if workers != 1 else ''}")
    return "\n".join(lines)


def write_json(where: str, results: list[BagResult], *, engine: str, workers: int,
               wall_s: float | None = None) -> None:
    frames = sum(r.frames for r in results if r.result == "ok")
    wall = wall_s if wall_s is not None else sum(r.wall_s for r in results)
    data = {"bags": [r.to_json() for r in results],
            "total": {"bags": len(results),
                      **{k: sum(r.result == k for r in results) for k in ("ok", "skipped", "failed")},
                      "frames": frames, "wall_s": round(wall, 3),
                      "frames_per_s": round(frames / wall, 3) if wall > 0 else None,
                      "engine": engine, "workers": workers}}
    text = json.dumps(data, indent=1) + "\n"
    if where == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
    else:
        tmp = Path(where).with_name(f".{Path(where).name}.{os.getpid()}.partial")
        tmp.write_text(text)
        os.replace(tmp, where)


# --------------------------------------------------------------------------- one job (any worker)

class _Throttle:
    """Counts frames; hands the count to `send` at most every PROGRESS_PERIOD_S."""

    def __init__(self, send: Callable[[int], None]) -> None:
        self.send, self.pending, self.last = send, 0, time.monotonic()

    def __call__(self) -> None:
        self.pending += 1
        if time.monotonic() - self.last >= PROGRESS_PERIOD_S:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.send(self.pending)
            self.pending, self.last = 0, time.monotonic()


def _one_torch_thread() -> None:
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def run_job(job: Job, options: dict, send_frames: Callable[[int], None]) -> BagResult:
    """Replays one bag with the process's cached model; any failure becomes the result."""
    from mfpm_ros.bags.replay import replay

    throttle = _Throttle(send_frames)
    result = BagResult(bag=job.name, input=job.input, output=job.output)
    try:
        summary = replay(job.input, job.output, **options, on_frame=throttle, reuse_model=True)
        result = BagResult.from_summary(job.name, job.input, summary)
    except (BagError, ValueError) as error:        # ModelFileError is a ValueError
        result.result, result.reason = "failed", str(error)
    except Exception as error:  # noqa: BLE001 - one bag's bug must not stop the others
        result.result, result.reason = "failed", f"internal error ({type(error).__name__}: {error})"
    throttle.flush()
    return result


# --------------------------------------------------------------------------- process pool

def _raise_interrupt(_signum, _frame) -> None:
    raise KeyboardInterrupt


def _worker(tasks, events, options: dict) -> None:
    """A pool process: replays jobs from `tasks` until None; reports on `events`."""
    # Ctrl-C reaches the whole process group: the parent decides, and stops workers with
    # SIGTERM, which unwinds the replay (its temporary output file is deleted).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        _one_torch_thread()
        while True:
            job = tasks.get()
            if job is None:
                # Done: nothing left to clean up, so a late SIGTERM may simply end the process.
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                return
            events.put(("start", job.index, os.getpid()))
            result = run_job(job, options,
                             lambda n, i=job.index: events.put(("frames", i, n)))
            events.put(("done", job.index, result))
    except KeyboardInterrupt:
        events.cancel_join_thread()


class ProcessPool:
    """`workers` spawned processes fed from a queue (a dead worker fails only its own bag)."""

    def __init__(self, workers: int, options: dict) -> None:
        import multiprocessing

        # spawn, not fork: a fresh interpreter per worker, no torch threads inherited.
        ctx = multiprocessing.get_context("spawn")
        self.tasks, self.events = ctx.Queue(), ctx.Queue()
        self.processes = [ctx.Process(target=_worker, args=(self.tasks, self.events, options),
                                      daemon=True, name=f"mfpm_replay worker {i}")
                          for i in range(workers)]
        self.pids: dict[int, int] = {}          # job index -> pid of the worker that ran it

    def run(self, jobs: list[Job], on_event: Callable[[str, int, object], None]) -> None:
        for p in self.processes:
            p.start()
        for job in jobs:
            self.tasks.put(job)
        for _ in self.processes:
            self.tasks.put(None)
        pending = {job.index for job in jobs}
        running: dict[int, int] = {}            # pid -> job index
        while pending:
            try:
                kind, index, payload = self.events.get(timeout=0.5)
            except queue.Empty:
                self._fail_dead(running, pending, on_event)
                continue
            if kind == "start":
                running[payload] = index
                self.pids[index] = payload
            elif kind == "done":
                running = {pid: i for pid, i in running.items() if i != index}
                pending.discard(index)
            on_event(kind, index, payload)

    def _fail_dead(self, running: dict, pending: set, on_event) -> None:
        for p in self.processes:
            if p.exitcode is not None and p.pid in running:
                index = running.pop(p.pid)
                pending.discard(index)
                on_event("died", index, p.exitcode)
        if pending and not any(p.is_alive() for p in self.processes):
            for index in sorted(pending):
                on_event("died", index, None)
            pending.clear()

    def stop(self, interrupt: bool = True) -> None:
        """Stops every worker (SIGTERM, then SIGKILL after STOP_GRACE_S) and waits for them;
        interrupt=False: waits for workers that were told there is no more work."""
        for p in self.processes if interrupt else ():
            if p.is_alive():
                try:
                    os.kill(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + STOP_GRACE_S
        for p in self.processes:
            if p.pid is not None:
                p.join(max(0.0, deadline - time.monotonic()))
                if p.is_alive():
                    p.kill()
                    p.join()

    def close(self) -> None:
        self.stop(interrupt=False)
        for q in (self.tasks, self.events):
            q.cancel_join_thread()
            q.close()

    def worker_pids(self) -> list[int]:
        return [p.pid for p in self.processes if p.pid is not None]


# --------------------------------------------------------------------------- Ray

class RayProgress:
    """A Ray actor the tasks report to; the driver takes what arrived since it last asked."""

    def __init__(self) -> None:
        self.events: list = []

    def add(self, event) -> None:
        self.events.append(event)

    def take(self) -> list:
        events, self.events = self.events, []
        return events


def _ray_task(job: Job, options: dict, progress) -> BagResult:
    _one_torch_thread()
    progress.add.remote(("start", job.index, os.getpid()))
    return run_job(job, options, lambda n: progress.add.remote(("frames", job.index, n)))


class RayRunner:
    """One Ray task per bag on the cluster at `address` ('auto': the running cluster or a new
    local instance; 'local': a new local instance; else host:port or ray://host:port)."""

    def __init__(self, address: str, workers: int, options: dict) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("--ray needs Ray: pip install mfpm_ros[ray]") from None
        self.ray, self.options, self.pids = ray, options, {}
        local = dict(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     logging_level="ERROR", configure_logging=True)
        if address == "local":
            ray.init(**local)
        elif address == "auto":
            try:
                ray.init(address="auto", log_to_driver=False, logging_level="ERROR")
            except ConnectionError:
                ray.init(**local)
        else:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self.refs: dict = {}

    def run(self, jobs: list[Job], on_event: Callable[[str, int, object], None]) -> None:
        ray = self.ray
        progress = ray.remote(num_cpus=0)(RayProgress).remote()
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        self.refs = {task.remote(job, self.options, progress): job for job in jobs}
        pending = dict(self.refs)

        def drain() -> None:
            for kind, index, payload in ray.get(progress.take.remote()):
                if kind == "start":
                    self.pids[index] = payload
                on_event(kind, index, payload)

        while pending:
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=PROGRESS_PERIOD_S)
            drain()
            for ref in done:
                job = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as error:  # noqa: BLE001 - a crashed task fails its bag only
                    on_event("died", job.index, f"{type(error).__name__}: {error}")
                    continue
                on_event("done", job.index, result)
        drain()

    def stop(self) -> None:
        for ref in self.refs:
            try:
                self.ray.cancel(ref)        # KeyboardInterrupt in the task: replay cleans up
            except Exception:  # noqa: BLE001 - already finished
                pass
        deadline = time.monotonic() + STOP_GRACE_S
        remaining = list(self.refs)
        while remaining and time.monotonic() < deadline:
            _, remaining = self.ray.wait(remaining, num_returns=len(remaining), timeout=0.5)

    def close(self) -> None:
        self.ray.shutdown()


# --------------------------------------------------------------------------- the run

def _progress_bar(total: int):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", file=sys.stderr, dynamic_ncols=True, leave=False)


def _remove_partials(jobs: list[Job], pids: Iterable[int]) -> None:
    """Temporary outputs of stopped workers (BagWriter's `.NAME.PID.partial`)."""
    pids = set(pids)
    for job in jobs:
        out = Path(job.output)
        for pid in pids:
            out.with_name(f".{out.name}.{pid}.partial").unlink(missing_ok=True)


def run_many(jobs: list[Job], options: dict, *, workers: int, ray_address: str | None = None,
             overwrite: bool = False) -> tuple[list[BagResult], str, int]:
    """Replays the jobs; returns (results in job order, engine, workers). Raises
    KeyboardInterrupt after stopping everything when interrupted."""
    results: dict[int, BagResult] = {}
    todo: list[Job] = []
    for job in jobs:
        if not overwrite and complete_output(job.output):
            results[job.index] = BagResult(job.name, job.input, job.output, "skipped",
                                           frames=open_bag(job.output).count("/mfpm/joints"))
        else:
            todo.append(job)
    expected: dict[int, int] = {}
    for job in todo:
        try:   # the summary only: cheap; a bag that cannot be opened fails here, in its row
            expected[job.index] = open_bag(job.input).count(options.get("input_topic",
                                                                        "/keypoints"))
        except BagError as error:
            results[job.index] = BagResult(job.name, job.input, job.output, "failed", str(error))
            _say(f"error: {error}")
    todo = [job for job in todo if job.index not in results]
    by_index = {job.index: job for job in jobs}
    engine = "ray" if ray_address else "process"
    if not todo:
        return [results[j.index] for j in jobs], engine, 0
    workers = max(1, min(workers, len(todo)))
    bar = _progress_bar(sum(expected.values()))
    done_frames: dict[int, int] = {}

    def on_event(kind: str, index: int, payload) -> None:
        if kind == "frames":
            done_frames[index] = done_frames.get(index, 0) + payload
            if bar is not None:
                bar.update(payload)
            return
        if kind == "start":
            return
        job = by_index[index]
        if kind == "died":
            reason = (f"its worker died (exit code {payload})" if isinstance(payload, int)
                      else f"its worker failed ({payload})" if payload else "no worker left")
            result = BagResult(job.name, job.input, job.output, "failed", reason)
        else:
            result = payload
        results[index] = result
        if bar is not None:      # a failed bag's unread frames leave the total
            bar.total -= expected[index] - done_frames.get(index, 0) if result.result != "ok" else 0
            bar.refresh()
        if result.result == "failed":
            _say(f"error: {result.reason}" if result.reason.startswith(job.input)
                 else f"error: {job.input}: {result.reason}")

    runner = RayRunner(ray_address, workers, options) if ray_address else \
        ProcessPool(workers, options)
    workers = getattr(runner, "workers", workers)
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        runner.run(todo, on_event)
    except KeyboardInterrupt:
        runner.stop()
        pids = runner.pids.values() if ray_address else runner.worker_pids()
        _remove_partials(todo, pids)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous_term)
        if bar is not None:
            bar.close()
        runner.close()
    return [results[j.index] for j in jobs], engine, workers


def default_jobs() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def main_many(args, options: dict) -> int:
    """mfpm_replay with many inputs: exit 0 when every bag was replayed or skipped, 1 when any
    failed (or nothing could be planned), 130 when interrupted."""
    if args.jobs is not None and args.jobs < 1:
        _say(f"error: --jobs must be at least 1 (got {args.jobs})")
        return 1
    try:
        jobs = make_jobs(args.inputs, args.output)
    except ValueError as error:
        _say(f"error: {error}")
        return 1
    started = time.perf_counter()
    try:
        results, engine, workers = run_many(jobs, options, workers=args.jobs or default_jobs(),
                                            ray_address=args.ray, overwrite=args.overwrite)
    except KeyboardInterrupt:
        _say("interrupted; the bags being replayed were not written (finished outputs are kept)")
        return 130
    except (ValueError, ConnectionError, RuntimeError) as error:   # e.g. no Ray, no cluster
        _say(f"error: {error}")
        return 1
    wall_s = time.perf_counter() - started
    text = table(results, wall_s, workers, engine)
    print(text, file=sys.stderr if args.json == "-" else sys.stdout, flush=True)
    if args.json:
        write_json(args.json, results, engine=engine, workers=workers, wall_s=wall_s)
    return 1 if any(r.result == "failed" for r in results) else 0
