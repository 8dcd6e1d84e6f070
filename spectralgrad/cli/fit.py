"""`spectralgrad fit`: run a fit config, show progress, checkpoint, write the report;
with `--starts N`, N starts spread over the devices (`fit.starts`); with
`--coordinator` too, over several processes or hosts (`cli.distributed`).

Across processes every process checks its flags and loads the fit config, and
none starts a fit unless every one passed (`distributed.agree`). Each process
runs its share of the starts (`starts.deal`: start k on process k % P) on its
own devices. When all have finished (`distributed.wait_for_all`), every
process's finished starts (their results, parameter vectors and report
images) are gathered (`distributed.gather_bytes`), and process 0 writes every
`start_K/`, the best and `starts.json` exactly as one process would have;
the others write nothing. Only process 0's own starts write checkpoints while
they run.

Kept apart from `cli.py` so that the command's parser stays one small table.
"""

from __future__ import annotations

import math
import pathlib
import sys
import time
from typing import TYPE_CHECKING

from spectralgrad.cli import distributed, interrupt
from spectralgrad.cli.progress import Progress
from spectralgrad.errors import ConfigError
from spectralgrad.fit.config import load_fit_config
from spectralgrad.fit.layout import fmt
from spectralgrad.fit.report import write_json, write_report
from spectralgrad.fit.spec import SOLVERS
from spectralgrad.fit.starts import (
    Batch,
    StartRun,
    batch_devices,
    best_start,
    deal,
    draw_starts,
    one_start_spec,
    pack_batch,
    run_starts,
    spread,
    unpack_batch,
)
from spectralgrad.io import images as io
from spectralgrad.scene.checks import check_fit_memory

if TYPE_CHECKING:
    from spectralgrad.fit.result import FitResult

__all__ = ["check_flags", "run_fit", "summary"]


def _check_output_dir(path) -> pathlib.Path:
    """Fail before any work if the fit's output directory cannot be made or written.

    Nothing is created here: a missing directory is made by `_make_output_dir`
    once the fit config has been validated, and only its parent must exist.
    """
    out = pathlib.Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(str(out), "is a file; the fit writes a directory")
    if out.is_dir():
        io.check_writable(out, str(out))
        return out
    parent = out.parent if str(out.parent) else pathlib.Path(".")
    if not parent.is_dir():
        raise ConfigError(str(out), f"the parent folder {parent} does not exist")
    io.check_writable(parent, str(out))
    return out


def _make_output_dir(out: pathlib.Path) -> bool:
    """Create the output directory if it is missing; True if this call made it."""
    if out.is_dir():
        return False
    try:
        out.mkdir()
    except OSError as e:
        raise ConfigError(str(out), f"cannot create the output directory: {e.strerror}") from None
    return True


class _Reporter:
    """A one-line progress bar with the loss on a terminal, and a checkpoint file.

    The checkpoint (`result.json` with `"status": "running"`) is rewritten after
    the first step and then at most every `every` seconds, so even a killed fit
    leaves its last values behind; the final report replaces it.
    """

    def __init__(self, progress: Progress, out: pathlib.Path, spec, max_steps, every=2.0):
        self.progress, self.out, self.every = progress, out, every
        self.stages = [s.label() for s in spec.stages]
        self.max_steps = [s.max_steps or max_steps for s in spec.stages]
        self.last = -math.inf
        self.start = time.perf_counter()

    def __call__(self, info):
        k = info["stage"]
        if self.progress.enabled:
            done = sum(self.max_steps[:k])
            total = sum(self.max_steps)
            width = 24
            filled = min(width, int(width * info["step"] / max(total, 1)))
            bar = "#" * filled + "." * (width - filled)
            self.progress.stream.write(
                f"\r[{bar}] stage {k + 1}/{len(self.stages)} ({self.stages[k]}) "
                f"step {info['step'] - done if info['step'] > done else info['step']} "
                f"loss {info['loss']:.3e}   "
            )
            self.progress.stream.flush()
        now = time.perf_counter()
        if now - self.last >= self.every:
            self.last = now
            loss = info["loss"]
            write_json(
                self.out / "result.json",
                {
                    "status": "running",
                    "stage": k,
                    "steps": info["step"],
                    "loss": loss if math.isfinite(loss) else None,
                    "values": info["values"],
                    "elapsed": now - self.start,
                },
            )

    def close(self):
        if self.progress.enabled:
            self.progress.stream.write("\n")
            self.progress.stream.flush()


def summary(result: FitResult) -> str:
    """A few lines a person reads after a fit."""
    lines = []
    for name in result.parameters:
        value, truth = result.values[name], result.truth[name]
        unc = (result.uncertainty or {}).get(name)
        text = f"{name} = {_short(value)}"
        if unc is not None:
            text += f" ± {_short(unc)}"
        text += f"  (initial {_short(result.initial[name])}, truth {_short(truth)})"
        lines.append(text)
    status = "converged" if result.converged else f"did not converge: {result.message}"
    lines.append(
        f"{status}; {result.steps} steps, loss {result.loss:.3e}, {result.wall_time:.1f} s"
    )
    return "\n".join(lines)


def _short(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return f"{v:.6g}"


_SHARED = "expected N > 1 with --coordinator: the processes share out the starts"


def check_flags(args) -> int:
    """`--starts` (returned) and `--seed`, and that several processes have
    starts to share; checked before the processes join."""
    count = getattr(args, "starts", 1)
    if not isinstance(count, int) or count < 1:
        raise ConfigError("--starts", "expected a positive integer", count)
    if getattr(args, "coordinator", None) is not None and count == 1:
        raise ConfigError("--starts", _SHARED, count)
    seed = getattr(args, "seed", 0)
    if not isinstance(seed, int) or seed < 0:
        raise ConfigError("--seed", "expected a non-negative integer", seed)
    return count


def run_fit(args, overrides) -> int:
    """The `fit` command (see `cli.py`)."""
    import jax

    several = jax.process_count() > 1
    if several:
        # Every process must reach each collective below: Ctrl-C is only
        # recorded, and the batch polls for it (and for the others' stop).
        interrupt.hold()
    writer = distributed.writes_output()
    progress = Progress(args.quiet or not writer)
    try:
        out, spec, kw, initials = _prepare(args, overrides, progress, writer)
    except BaseException:
        distributed.agree(False)  # the other processes stop too
        raise
    if not distributed.agree(True):
        raise ConfigError("--coordinator", "another process stopped; its error says why")
    if initials is not None:
        return _run_starts(args, spec, kw, progress, out, initials, writer)
    return _run_one(args, spec, kw, progress, out)


def _prepare(args, overrides, progress, writer: bool):
    """Every check before any work: the output folder (checked by the process
    that writes it), the flags, the fit config and the starts (`None`: one)."""
    count = check_flags(args)
    out = _check_output_dir(args.output) if writer else pathlib.Path(args.output)
    with progress.step(f"loading {args.config}"):
        spec = load_fit_config(args.config, overrides)
        if count == 1:
            spec = one_start_spec(spec, args.devices)
        check_fit_memory([t.scene.structure for t in spec.targets])
    kw = {}
    if args.solver is not None:
        if args.solver not in SOLVERS:
            raise ConfigError("--solver", f"expected one of {', '.join(SOLVERS)}", args.solver)
        kw["solver"] = args.solver
    if args.max_steps is not None:
        if args.max_steps < 1:
            raise ConfigError("--max-steps", "expected a positive integer", args.max_steps)
        kw["max_steps"] = args.max_steps
    initials = draw_starts(spec, count, args.seed, "--starts") if count > 1 else None
    return out, spec, kw, initials


def _run_one(args, spec, kw, progress, out) -> int:
    """A fit from one start: `DIR/result.json` and `DIR/fit.png`."""
    created = _make_output_dir(out)
    reporter = _Reporter(progress, out, spec, kw.get("max_steps", spec.max_steps))
    try:
        result = spec.run(callback=reporter, **kw)
    except BaseException:
        # A failure before the first checkpoint leaves no empty directory behind;
        # a directory that existed before, or holds anything, is kept.
        if created and not any(out.iterdir()):
            out.rmdir()
        raise
    finally:
        reporter.close()
    # An interrupt that was swallowed (see interrupt.py) still ends the fit as one.
    interrupted = interrupt.acknowledge() or result.interrupted
    with progress.step(f"writing {out / 'result.json'} and fit.png"):
        write_report(result, out)
    if not args.quiet:
        print(summary(result))
    if interrupted:
        print(f"spectralgrad: interrupted; wrote the fit so far to {out}", file=sys.stderr)
        return 130
    if not result.converged:
        print(f"spectralgrad: the fit did not converge: {result.message}", file=sys.stderr)
        return 3
    return 0


def _start_line(run: StartRun) -> str:
    r = run.result
    status = "converged" if r.converged else f"did not converge ({r.result})"
    if r.interrupted:
        status = "interrupted"
    return (
        f"start {run.index} on {run.device}: {status}; {r.steps} steps, "
        f"loss {r.loss:.3e}, {r.wall_time:.1f} s"
    )


def _checkpoints(out: pathlib.Path, spec, max_steps):
    """Per start, the checkpoint writer of `DIR/start_K/result.json` (made on
    its first write, in the start's worker thread)."""

    def make(i):
        folder = out / f"start_{i}"
        reporter = _Reporter(Progress(quiet=True), folder, spec, max_steps)

        def write(info):
            folder.mkdir(exist_ok=True)
            reporter(info)

        return write

    return make


def _starts_json(batch, best, seed, processes: int = 1) -> dict:
    runs = []
    for run in batch.runs:
        r = run.result
        entry = {"start": run.index, "process": run.process, "device": run.device}
        if r is None:
            entry["status"] = "not started"
        else:
            entry.update(
                status="interrupted" if r.interrupted else "done",
                converged=r.converged,
                result=r.result,
                loss=fmt(r.loss),
                steps=r.steps,
                initial=r.initial,
                values=r.values,
                wall_time=r.wall_time,
            )
        runs.append(entry)
    return {
        "starts": len(batch.runs),
        "seed": seed,
        "processes": processes,
        "devices": batch.devices,
        "best": best.index if best is not None else None,
        "converged": sum(1 for r in batch.runs if r.result is not None and r.result.converged),
        "interrupted": batch.interrupted,
        "wall_time": batch.wall_time,
        "spread": spread(batch.runs),
        "runs": runs,
    }


def _run_starts(args, spec, kw, progress, out, initials, writer: bool) -> int:
    """`fit --starts N`: every start in `DIR/start_K/`, the best in `DIR`,
    and `DIR/starts.json` (written by process 0 alone, for every process's
    starts)."""
    import jax

    processes = jax.process_count()
    if writer:
        _make_output_dir(out)
    written: set[int] = set()

    def write(run: StartRun) -> None:
        write_report(run.result, out / f"start_{run.index}")
        written.add(run.index)
        if not args.quiet:
            print(_start_line(run), flush=True)

    def stop() -> bool:
        if interrupt.requested():
            distributed.signal_stop()
            return True
        return distributed.stop_signalled()

    count = len(initials)
    mine = deal(count, processes, jax.process_index())
    devices = batch_devices(args.devices)
    used = min(len(devices), max(1, len(mine)))
    if writer and not args.quiet:
        where = f"{used} device{'s' if used > 1 else ''}"
        if processes > 1:
            where = f"{processes} processes ({len(mine)} here on {where})"
        print(f"{count} starts on {where}", flush=True)
    checkpoints = _checkpoints(out, spec, kw.get("max_steps", spec.max_steps)) if writer else None
    begun, failure = time.perf_counter(), None
    try:
        batch = run_starts(
            spec,
            [initials[k] for k in mine],
            devices,
            indices=mine,
            overrides=lambda i: kw,
            callback=checkpoints,
            on_done=write if writer else None,
            stop_requested=stop if processes > 1 else interrupt.requested,
        )
    except Exception as e:
        if processes == 1:
            raise
        # The others stop too, and this process still takes part in the
        # gather (its starts as not begun), then ends with its error.
        distributed.signal_stop()
        failure = e
        runs = [StartRun(k, dict(initials[k]), process=jax.process_index()) for k in mine]
        batch = Batch(runs, True, time.perf_counter() - begun, [])
    interrupted = interrupt.acknowledge() or batch.interrupted
    if processes > 1:
        if interrupted:
            distributed.signal_stop()
        # A Ctrl-C while this process waits for the others stops their fits.
        distributed.wait_for_all("starts", interrupt.requested)
        batch = _merged(distributed.gather_bytes(pack_batch(batch)), time.perf_counter() - begun)
        interrupted = interrupt.acknowledge() or interrupted or batch.interrupted
    best = best_start(batch.runs)
    if failure is not None and not writer:
        raise failure
    if not writer:
        if interrupted:
            print("spectralgrad: interrupted; process 0 writes the starts so far", file=sys.stderr)
        return _exit_code(interrupted, best, None)
    with progress.step(f"writing {out}"):
        for run in batch.runs:
            if run.result is not None and run.index not in written:
                write_report(run.result, out / f"start_{run.index}")
                if processes > 1 and not args.quiet:
                    print(_start_line(run), flush=True)
        if best is not None:
            write_report(best.result, out)
        write_json(out / "starts.json", _starts_json(batch, best, args.seed, processes))
    if failure is not None:
        raise failure
    if not args.quiet:
        if best is not None:
            print(f"best: start {best.index}")
            print(summary(best.result))
        for name, s in spread(batch.runs).items():
            print(
                f"{name}: min {_short(s['min'])}, median {_short(s['median'])}, "
                f"max {_short(s['max'])} over {s['count']} converged starts"
            )
        print(f"{count} starts in {batch.wall_time:.1f} s on {', '.join(batch.devices)}")
    return _exit_code(interrupted, best, out)


def _merged(parts: list[bytes], wall_time: float) -> Batch:
    """One batch of every process's share (`parts`, in process order): the
    starts in order, the devices in process order, and the wall time until
    the last process finished."""
    shares = [unpack_batch(part) for part in parts]
    runs = sorted((run for share in shares for run in share.runs), key=lambda r: r.index)
    return Batch(
        runs,
        any(share.interrupted for share in shares),
        wall_time,
        [device for share in shares for device in share.devices],
    )


def _exit_code(interrupted: bool, best: StartRun | None, out) -> int:
    """130 interrupted, 3 if the best start did not converge, else 0; the
    reason on standard error where `out` was written (`None`: no message)."""
    if interrupted:
        if out is not None:
            print(f"spectralgrad: interrupted; wrote the starts so far to {out}", file=sys.stderr)
        return 130
    if best is None or not best.result.converged:
        if out is not None:
            why = best.result.message if best is not None else "no start finished"
            print(f"spectralgrad: the best start did not converge: {why}", file=sys.stderr)
        return 3
    return 0
