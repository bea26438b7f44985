"""Run a plan (gnc_meta.pipeline.plan) on Ray: one task per step, one CPU each, on this machine
(`ray.init()` with one worker per core) or on an existing cluster (`address`).

Each task writes its own results directory through the stages' atomic writes. A task
decides from the disk, when it starts, whether to train from scratch, resume a checkpoint
or skip: so a task that Ray retries after its worker died, and a reproduce killed and run
again, both continue from the last checkpoint. Tables are written here in the driver, as
soon as their evaluations are done (they take a second). Ray is an optional extra
(pip install -e ".[cluster]"); nothing else in gnc-meta imports it.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from gnc_meta import experiments
from gnc_meta.common import io, layout
from gnc_meta.common.errors import UserError
from gnc_meta.guidance.catalog import parse_policy
from gnc_meta.pipeline import plan, stages
from gnc_meta.reporting import tables

TASK_RETRIES = 3  # a worker that dies (killed, out of memory) is replaced and its task rerun
# A re-evaluated summary this close to the committed one is the same result: with the same episodes,
# another CPU's numpy sums the 10,000 values in another order (about 1e-15 relative).
ROUNDING = 1e-12
# On another kind of CPU the float32 policy arithmetic (MKL's kernels and torch's vectorised ones
# are chosen per CPU) moves the last bits of the actions, and the trajectories part from there:
# re-evaluated on an AMD EPYC, the committed rows' table cells moved by at most 2.6e-2 relative,
# most by under 1e-6 (docs/findings.md, "Another CPU"). Within this, another CPU's result is ours.
CROSS_CPU_CELLS = 5e-2


def execute_step(step: plan.Step, results_dir: Path, report: Callable[[dict], None] = lambda _: None) -> dict:
    """Run one step where this process is (a Ray worker, or a test); returns what it did."""
    import torch

    torch.set_num_threads(1)  # one task per core
    report({"started": True})
    spec = experiments.get_variant(step.experiment)
    start = time.perf_counter()
    if step.kind == "train":
        state, reason, saved = plan.training_state(step, results_dir)
        report({"note": f"resumed from update {saved['update']}" if state == "resume" else reason})
        cfg = plan.train_config(step)

        def on_update(row):
            report({"done": row["update"], "total": cfg.updates})

        result = stages.train_row(spec, parse_policy(step.policy), step.seed, results_dir, step.train_episodes or None,
                                  resume=state == "resume", restart=state == "redo", on_update=on_update)
        resumed = f"resumed from update {saved['update']}" if state == "resume" else ""
        return {"state": state, "note": resumed, "updates": result.updates, "wall_s": time.perf_counter() - start}
    if step.kind == "evaluate":
        report({"total": step.test_episodes, "done": 0})
        done = [0]

        def on_step(k):
            done[0] += k
            report({"done": done[0], "total": step.test_episodes})

        result = stages.evaluate_row(spec, parse_policy(step.policy), step.test_episodes, plan.TEST_SEED, results_dir,
                                     train_seed=step.seed, on_step=on_step)
        return {"state": "run", "success_rate": result.summary["success_rate"],
                "wall_s": time.perf_counter() - start}
    if step.kind == "verify":
        report({"total": step.test_episodes, "done": 0})
        return {"state": "verified", "note": verify_evaluation(step, results_dir),
                "wall_s": time.perf_counter() - start}
    if step.kind == "tune":
        stages.tune_drdv(spec, plan.TUNE_EPISODES, plan.TUNE_LOW, plan.TUNE_HIGH, results_dir)
        return {"state": "run", "wall_s": time.perf_counter() - start}
    if step.kind == "table":
        stages.write_tables(spec, results_dir)
        stages.write_seed_spread(spec, results_dir)
        return {"state": "run", "wall_s": time.perf_counter() - start}
    raise ValueError(f"unknown step kind {step.kind!r}")


def verify_evaluation(step: plan.Step, results_dir: Path) -> str:
    """Re-run a done evaluation in a scratch directory (with copies of the files it reads:
    the policy, or DR/DV's tuning) and check its summary.json against the one on disk: the same
    bytes, or values equal to ROUNDING, or (evaluated on another kind of CPU) table cells within
    CROSS_CPU_CELLS; otherwise say what moved most and on which CPUs."""
    import shutil
    import tempfile

    spec, pid = experiments.get_variant(step.experiment), parse_policy(step.policy)
    row = layout.seed_dir(results_dir, spec.name, pid.name, step.seed)
    with tempfile.TemporaryDirectory() as tmp:
        scratch = Path(tmp)
        copy = layout.seed_dir(scratch, spec.name, pid.name, step.seed)
        copy.mkdir(parents=True)
        if pid.learned:
            shutil.copy2(row / layout.POLICY_FILE, copy / layout.POLICY_FILE)
        elif layout.tuning_path(results_dir, spec.name).exists():
            shutil.copy2(layout.tuning_path(results_dir, spec.name), layout.tuning_path(scratch, spec.name))
        stages.evaluate_row(spec, pid, step.test_episodes, plan.TEST_SEED, scratch, train_seed=step.seed)
        again = (copy / layout.SUMMARY_FILE).read_bytes()
    committed = (row / layout.SUMMARY_FILE).read_bytes()
    if again == committed:
        return "summary identical"
    old, new = json.loads(committed), json.loads(again)
    for name in new.get("outcomes", {}):  # an outcome added since (glideslope) did not occur in older rows
        old.setdefault("outcomes", {}).setdefault(name, 0)
    where, rel = largest_difference(old, new)
    if rel == 0:
        return "summary values identical (the file on disk is in an older format)"
    if rel <= ROUNDING:
        return f"summary equal to rounding (largest relative difference {rel:.1e}, in {where})"
    # The tables' cells, which the largest difference (often a near-zero minimum) may not be.
    cells = largest_difference({q: {s: old[q][s] for s in tables.STATS} for q in tables.SUMMARY_STATS},
                               {q: {s: new[q][s] for s in tables.STATS} for q in tables.SUMMARY_STATS})
    manifest = row / layout.MANIFEST_FILE
    recorded = io.read_json(manifest).get("environment", {}).get("cpu") if manifest.exists() else None
    if recorded and recorded != io.cpu_model() and cells[1] <= CROSS_CPU_CELLS:
        return (f"summary within the cross-CPU tolerance ({CROSS_CPU_CELLS:g} relative in the tables' cells: "
                f"{cells[1]:.1e}, in {cells[0]}); evaluated on {recorded}, re-run on {io.cpu_model()}")
    raise RuntimeError(
        f"re-evaluated, {row / layout.SUMMARY_FILE} came out different (largest relative difference {rel:.1e}, "
        f"in {where}; in the tables' cells {cells[1]:.1e}, in {cells[0]}); evaluated on "
        f"{recorded or 'an unrecorded CPU'}, re-run on {io.cpu_model()}: "
        + (f"beyond the cross-CPU tolerance, {CROSS_CPU_CELLS:g} relative in the tables' cells (docs/findings.md, "
           "'Another CPU')" if recorded and recorded != io.cpu_model()
           else "on the same kind of CPU the code no longer gives the committed numbers"))


def largest_difference(committed, again, where: str = "the summary") -> tuple[str, float]:
    """The summary entry (a dotted key) whose value moved most relative to the committed value,
    and by how much; inf where an entry appeared, vanished or is not a number."""
    if isinstance(committed, dict) and isinstance(again, dict) and committed.keys() == again.keys():
        inner = "" if where == "the summary" else f"{where}."
        return max((largest_difference(committed[k], again[k], inner + k) for k in committed),
                   key=lambda found: found[1], default=(where, 0.0))
    if committed == again:
        return where, 0.0
    numbers = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (committed, again))
    return where, abs(again - committed) / max(abs(committed), 1e-300) if numbers else float("inf")


def _ray():
    try:
        import ray
    except ImportError:
        raise UserError("gnc-meta reproduce runs on Ray, which is not installed; "
                        "pip install -e \".[cluster]\" (or pip install ray)") from None
    return ray


def _start_time(pid: int) -> str | None:
    """The process's start time (clock ticks since boot; Linux), None if it is gone: with the
    pid it names one process, whatever pid the system reuses later."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22, counted after the command name


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            ppid = int(Path(entry, "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], list(children.get(pid, []))
    while todo:
        out.append(todo.pop())
        todo.extend(children.get(out[-1], []))
    return out


def _ray_records() -> Path:
    import tempfile

    return Path(tempfile.gettempdir()) / f"gnc-meta-ray-{os.getuid() if hasattr(os, 'getuid') else 0}"


def stop_leftovers() -> int:
    """Stop the Ray processes of earlier local `reproduce` runs whose driver is gone (killed with
    SIGKILL, it could not shut them down: Ray's agents outlive it). Returns how many."""
    import signal

    stopped = 0
    for record in sorted(_ray_records().glob("*.json")):
        try:
            saved = json.loads(record.read_text())
            if _start_time(saved["driver"][0]) == saved["driver"][1]:
                continue  # that reproduce is still running
            for pid, started in saved["processes"]:
                if _start_time(pid) == started:
                    os.kill(pid, signal.SIGKILL)  # Ray's agents ignore SIGTERM
                    stopped += 1
        except (OSError, ValueError, KeyError, TypeError):
            pass  # a process that ended meanwhile, or a record another user cannot touch
        record.unlink(missing_ok=True)
    return stopped


def _record_local_ray() -> Path | None:
    """Note this driver's Ray processes for `stop_leftovers` (Linux: /proc); the path, or None."""
    me = os.getpid()
    if _start_time(me) is None:
        return None
    processes = [[pid, t] for pid in _descendants(me) if (t := _start_time(pid)) is not None]
    path = _ray_records() / f"{me}.json"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        io.write_json(path, {"driver": [me, _start_time(me)], "processes": processes})
    except OSError:
        return None
    return path


_LOCAL_RECORD: list[Path] = []


def start(address: str | None, workers: int | None):
    """Connect to the cluster at `address`, or start Ray here with `workers` CPUs."""
    ray = _ray()
    # Ray nices its workers (15) to keep its own daemons responsive; beside other jobs that
    # starves the trainings, so a local instance runs them at normal priority.
    os.environ.setdefault("RAY_worker_niceness", "0")
    options = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address:
        check_reachable(address)
    try:
        if address:
            ray.init(address=address, **options)
        else:
            stopped = stop_leftovers()
            if stopped:
                print(f"gnc-meta: stopped {stopped} Ray processes left by an earlier reproduce that was killed",
                      file=sys.stderr)
            ray.init(num_cpus=workers or os.cpu_count() or 1, **options)
            _LOCAL_RECORD[:] = [p for p in [_record_local_ray()] if p is not None]
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError or its own types
        where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"cannot start or reach {where} ({first}); check the address "
                        "(ray status there shows it), or leave --address out to run here") from None
    return ray


CONNECT_TIMEOUT_S = 5.0


def check_reachable(address: str) -> None:
    """Fail in seconds on an address nothing listens at (ray.init would retry for minutes).
    'auto' (the cluster on this machine) is left to Ray, which fails at once without one."""
    import socket

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"--address must be host:port (or ray://host:port, or auto), got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise UserError(f"cannot reach the Ray cluster at {address!r} ({exc.strerror or exc}); check the "
                        "address (ray status on the head node prints it), or leave --address out to run here") from None


@dataclass
class Event:
    step: str
    kind: str  # "queued" (submitted), "start" (a worker took it), "progress", "done", "failed"
    info: dict


def needs_ray(planned: list[plan.Planned]) -> bool:
    """Whether any step to run is a Ray task (tables are written in the driver)."""
    return any(p.todo and p.step.kind != "table" for p in planned)


def run(planned: list[plan.Planned], results_dir: Path, ray=None,
        on_event: Callable[[Event], None] = lambda _: None, poll_s: float = 0.5) -> dict[str, str]:
    """Run every step of the plan that is not done, dependencies first, on `ray` (from
    `start`; shut down at the end), and return each run step's outcome: "done", "failed: ...",
    or "skipped: ..." for the dependents of a failure."""
    todo = {p.step.id: p for p in planned if p.todo}
    outcome: dict[str, str] = {}
    if ray is None and needs_ray(planned):
        raise ValueError("this plan has Ray tasks: pass ray=start(...)")
    results_dir = results_dir.resolve()  # the workers' working directory is not ours
    board = _board(ray) if ray else None
    remote = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_remote_step) if ray else None
    running: dict = {}  # ObjectRef -> step id
    finished = {p.step.id for p in planned if not p.todo}
    try:
        while todo or running:
            progressed = False
            for sid, item in list(todo.items()):
                failed_need = next((n for n in item.step.needs if outcome.get(n, "").startswith(("failed", "skipped"))), None)
                if failed_need:
                    outcome[sid] = f"skipped: {failed_need} did not finish"
                    on_event(Event(sid, "failed", {"error": outcome[sid]}))
                    del todo[sid]
                    progressed = True
                elif all(n in finished for n in item.step.needs):
                    del todo[sid]
                    progressed = True
                    if item.step.kind == "table":  # a second's work: here, not a task
                        on_event(Event(sid, "start", {}))
                        _finish(sid, _local(item.step, results_dir), outcome, finished, on_event)
                    else:
                        on_event(Event(sid, "queued", {}))
                        running[remote.remote(item.step.to_dict(), str(results_dir), board)] = sid
            if not running:
                if todo and not progressed:  # cannot happen with a plan from gnc_meta.pipeline.plan
                    raise RuntimeError(f"steps wait on steps not in the plan: {sorted(todo)}")
                continue
            ready, _ = ray.wait(list(running), num_returns=1, timeout=poll_s)
            for ref in ready:
                sid = running.pop(ref)
                try:
                    result = {"ok": ray.get(ref)}
                except Exception as exc:  # the step raised, or its retries ran out
                    result = {"error": _reason(exc)}
                _finish(sid, result, outcome, finished, on_event)
            for sid, info in ray.get(board.take.remote()).items():
                if info.pop("started", False):
                    on_event(Event(sid, "start", {}))
                on_event(Event(sid, "progress", info))
    finally:
        if ray is not None:
            ray.shutdown()
            for record in _LOCAL_RECORD:
                record.unlink(missing_ok=True)
            _LOCAL_RECORD.clear()
    return outcome


def _finish(sid: str, result: dict, outcome: dict, finished: set, on_event) -> None:
    if "ok" in result:
        outcome[sid] = "done"
        finished.add(sid)
        on_event(Event(sid, "done", result["ok"]))
    else:
        outcome[sid] = f"failed: {result['error']}"
        on_event(Event(sid, "failed", result))


def _local(step: plan.Step, results_dir: Path) -> dict:
    try:
        return {"ok": execute_step(step, results_dir)}
    except Exception as exc:
        return {"error": _reason(exc)}


def _reason(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None) or exc  # a RayTaskError wraps the step's own exception
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[-1] if text else ''}".strip(": ")


def _remote_step(step: dict, results_dir: str, board) -> dict:
    sid = plan.Step.from_dict(step).id
    return execute_step(plan.Step.from_dict(step), Path(results_dir),
                        report=lambda info: board.put.remote(sid, info))


def _board(ray):
    """An actor where tasks leave their latest progress and the driver collects it."""

    class Board:
        def __init__(self):
            self.latest: dict[str, dict] = {}

        def put(self, sid: str, info: dict) -> None:
            self.latest.setdefault(sid, {}).update(info)

        def take(self) -> dict[str, dict]:
            latest, self.latest = self.latest, {}
            return latest

    return ray.remote(num_cpus=0)(Board).remote()
