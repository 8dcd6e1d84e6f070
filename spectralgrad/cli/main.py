"""The `spectralgrad` command.

    spectralgrad render CONFIG -o OUT [--set KEY=VALUE ...] [--width W] [--height H] [--spectral]
                               [--quiet] [--coordinator HOST:PORT --num-processes N --process-id I]
    spectralgrad info CONFIG [--set KEY=VALUE ...] [--width W] [--height H]
    spectralgrad trace CONFIG -o paths.json [--set KEY=VALUE ...]
    spectralgrad aim CONFIG --beam NAME --object PRISM [--wavelength NM]
    spectralgrad fit FIT_CONFIG -o DIR [--set KEY=VALUE ...] [--solver NAME] [--max-steps N]
                               [--starts N] [--seed S] [--devices auto|all|1]
                               [--coordinator HOST:PORT --num-processes N --process-id I]
    spectralgrad view CONFIG [--set KEY=VALUE ...] [--host 127.0.0.1] [--port 8080]

Every problem with the input prints one line naming the key or file and the
value, and exits with code 2. Outputs are written atomically.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from spectralgrad.cli import distributed, interrupt
from spectralgrad.errors import ConfigError

__all__ = ["main"]

EXIT_CODES = """exit codes:
  0    done
  1    internal error (a bug; SPECTRALGRAD_DEBUG=1 shows the traceback)
  2    bad input: a config key or value, --set, a data file or an output path
  3    fit: the solver did not converge (the best result is still written)
  130  interrupted (Ctrl-C); no output is written, except by fit, which writes its best
  141  standard output was closed early (e.g. piped into head), as for a tool killed by SIGPIPE"""


def _parser() -> argparse.ArgumentParser:
    from spectralgrad import __version__

    p = argparse.ArgumentParser(
        prog="spectralgrad",
        description=__doc__.split("\n\n")[0],
        epilog=EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"spectralgrad {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, what="scene config (TOML)"):
        sp.add_argument("config", help=what)
        sp.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a config value by its dotted path; VALUE is TOML",
        )
        sp.add_argument("--quiet", action="store_true", help="no progress output")

    def size(sp):
        sp.add_argument("--width", type=int, help="image width (overrides render.width)")
        sp.add_argument("--height", type=int, help="image height (overrides render.height)")

    r = sub.add_parser("render", help="render a scene to PNG, EXR or NPY")
    common(r)
    r.add_argument("-o", "--output", required=True, help="output image (.png, .exr, .npy)")
    size(r)
    r.add_argument(
        "--spectral",
        action="store_true",
        help="write per-bin spectral radiance to .exr or .npy (sets output.spectral)",
    )
    distributed.add_arguments(r)
    i = sub.add_parser("info", help="print a scene's structure and which passes run")
    common(i)
    size(i)
    t = sub.add_parser("trace", help="write every beam ray's path (events) to JSON")
    common(t)
    t.add_argument("-o", "--output", required=True, help="output file (.json)")
    a = sub.add_parser(
        "aim",
        help="print the position/target that send a beam through a prism at minimum deviation",
    )
    common(a)
    a.add_argument("--beam", required=True, help="the beam to aim (a [beams.NAME] table)")
    a.add_argument("--object", required=True, help="the glass prism to aim it at")
    a.add_argument("--wavelength", type=float, default=550.0, help="nm (default 550)")
    f = sub.add_parser(
        "fit",
        help="fit free scene parameters to target images (exit 3 if the solver did not "
        "converge, 130 if interrupted; both still write their best result)",
    )
    common(f, "fit config (TOML; names its scene config, see configs/fit_*.toml)")
    f.add_argument("-o", "--output", required=True, help="output directory (result.json, fit.png)")
    f.add_argument("--solver", help="override the fit config's solver.name")
    f.add_argument("--max-steps", type=int, help="override the fit config's solver.max_steps")
    f.add_argument(
        "--starts",
        type=int,
        default=1,
        metavar="N",
        help="fit from N starts (spread over --devices): the config's initial values, then "
        "N-1 drawn uniformly within the bounds; writes DIR/start_K/ for each, starts.json, "
        "and the best start's result.json and fit.png (default 1)",
    )
    f.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the random starts (default 0)"
    )
    f.add_argument(
        "--devices",
        choices=("auto", "all", "1"),
        default="auto",
        help="devices the fit runs on: a batch's starts are spread over them, each device its "
        "own starts; one start's renders split across them (all: as render.devices says): "
        "all, 1, or auto (all, except on a CPU, where one measured faster; default)",
    )
    distributed.add_arguments(
        f, "--starts N > 1 dealt out: start k on process k mod P; process 0 writes all"
    )
    v = sub.add_parser("view", help="serve the scene to a browser: orbit, zoom, parameter panel")
    common(v)
    v.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 serves "
        "every network the machine is on, to anyone who can reach it)",
    )
    v.add_argument(
        "--port", type=int, default=8080, help="port (default 8080; the next free one if taken)"
    )
    v.add_argument("--out", default="out/view", help="where the save button writes (out/view)")
    return p


def _overrides(args) -> list:
    from spectralgrad.config.paths import parse_assignment

    out = [parse_assignment(text) for text in args.set]
    for key in ("width", "height"):
        value = getattr(args, key, None)
        if value is not None:
            out.append((f"render.{key}", value))
    return out


def _render(args) -> int:
    import dataclasses

    import jax

    from spectralgrad.cli.progress import Progress
    from spectralgrad.io import images as io
    from spectralgrad.passes.compose import render
    from spectralgrad.scene.checks import check_memory
    from spectralgrad.scene.diagnostics import check_scene
    from spectralgrad.scene.load import load_scene

    writer = distributed.writes_output()
    progress = Progress(args.quiet or not writer)
    overrides = _overrides(args)
    check = io.check_spectral_path if args.spectral else io.check_output_path
    out = check(args.output) if writer else None
    if args.spectral:
        overrides.append(("output.spectral", True))
    with progress.step(f"loading {args.config}"):
        scene = load_scene(args.config, overrides)
        check_memory(scene.structure)
    spectral = scene.config["output"]["spectral"]
    if spectral and writer:
        io.check_spectral_path(out)
    with progress.step("checking for light lost silently"):
        # On this process's own devices: its results are read here.
        local = dataclasses.replace(scene.structure, devices=1)
        check_scene(scene.with_structure(local) if jax.process_count() > 1 else scene)
    with progress.step("rendering (compiles on first use)"):
        image = distributed.local_copy(render(scene))
        image.block_until_ready()
    if not writer:
        return 0
    interrupt.hold()  # from here an interrupt stops the write at its last check
    with progress.step(f"writing {out}"):
        if spectral:
            io.write_spectral_image(out, image, scene.structure.grid.centres)
        else:
            io.write_image(out, image)
    return 0


def _info(args) -> int:
    import warnings

    from spectralgrad.scene.describe import describe
    from spectralgrad.scene.diagnostics import SceneWarning, check_scene
    from spectralgrad.scene.load import load_scene

    with warnings.catch_warnings():  # listed below instead
        warnings.simplefilter("ignore", SceneWarning)
        scene = load_scene(args.config, _overrides(args))
        found = check_scene(scene, warn=False)
    text = describe(scene)
    text += "\nwarnings:" + (
        "".join(f"\n  {message}" for _, message in found) if found else " none"
    )
    interrupt.check()
    print(text)
    sys.stdout.flush()  # a closed pipe shows here, inside main's handlers
    return 0


def _trace(args) -> int:
    from spectralgrad.cli.progress import Progress
    from spectralgrad.io import images as io
    from spectralgrad.io.beam_paths import trace_paths, write_paths
    from spectralgrad.scene.checks import check_memory
    from spectralgrad.scene.load import load_scene

    progress = Progress(args.quiet)
    out = io.check_output_path(args.output, formats=(".json",))
    with progress.step(f"loading {args.config}"):
        scene = load_scene(args.config, _overrides(args))
        check_memory(scene.structure)
    if not scene.structure.optics.beam_names:
        raise ConfigError("beams", "the scene has no beam source to trace")
    with progress.step("tracing beams"):
        paths = trace_paths(scene)
    interrupt.hold()
    with progress.step(f"writing {out} ({len(paths['paths'])} paths)"):
        try:
            write_paths(out, paths)
        except OSError as e:
            raise ConfigError(str(out), f"cannot write: {e.strerror or e}") from None
    return 0


def _aim(args) -> int:
    from spectralgrad.scene.aim import aim_lines
    from spectralgrad.scene.load import load_scene

    scene = load_scene(args.config, _overrides(args))
    print(aim_lines(scene, args.beam, args.object, args.wavelength))
    return 0


def _fit(args) -> int:
    from spectralgrad.cli.fit import run_fit

    return run_fit(args, _overrides(args))


def _view(args) -> int:
    from spectralgrad.scene.load import load_scene
    from spectralgrad.viewer import view

    if not 0 <= args.port <= 65535:
        raise ConfigError("--port", "must be in 0..65535", args.port)
    scene = load_scene(args.config, _overrides(args))

    def log(message):
        print(message, flush=True)

    viewer = view(scene, args.host, args.port, out_dir=args.out, block=False, log=log)
    try:
        serve(viewer)
    finally:
        viewer.stop()
    return 0


# How often the serving loop looks at the interrupt record (seconds).
SERVE_POLL_S = 0.25


def serve(viewer) -> None:
    """Serve until Ctrl-C. The loop reads the interrupt record as well as
    waiting for `KeyboardInterrupt`: an interrupt whose exception Python
    dropped (raised in a garbage-collector callback, `cli.interrupt`) would
    otherwise leave the viewer serving."""
    while True:
        interrupt.check()
        time.sleep(SERVE_POLL_S)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    restore = interrupt.install()
    try:
        return _run(args)
    finally:
        if "jax" in sys.modules:
            distributed.leave()
        restore()


def _run(args) -> int:
    import warnings

    try:
        with interrupt.deferred():  # an interrupt here is raised once they are loaded
            from spectralgrad.cli.devices import show_cpu_devices
            from spectralgrad.cli.xla_cache import enable_compilation_cache
            from spectralgrad.passes import compose  # noqa: F401  (JAX, numpy, colour)
            from spectralgrad.scene import load  # noqa: F401
            from spectralgrad.scene.diagnostics import show_one_line

            warnings.showwarning = show_one_line  # a SceneWarning is one line on stderr
            show_cpu_devices()
        if args.command == "fit":
            from spectralgrad.cli.fit import check_flags

            check_flags(args)  # before joining: a bad flag must not wait for the others
        distributed.join(args)
        enable_compilation_cache()
        if args.command == "render":
            return _render(args)
        if args.command == "trace":
            return _trace(args)
        if args.command == "fit":
            return _fit(args)
        if args.command == "view":
            return _view(args)
        if args.command == "aim":
            return _aim(args)
        return _info(args)
    except ConfigError as e:
        print(f"spectralgrad: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("spectralgrad: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (`spectralgrad info ... | head -1`): end quietly
        # with the status of a tool killed by SIGPIPE. Standard output goes to
        # /dev/null so that flushing it at exit does not fail again.
        _silence_stdout()
        return 141
    except Exception as e:  # a bug: say so in one line unless debugging
        if os.environ.get("SPECTRALGRAD_DEBUG"):
            raise
        print(
            f"spectralgrad: internal error: {type(e).__name__}: {e} "
            "(set SPECTRALGRAD_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1


def _silence_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass  # standard output is not a file descriptor (captured in-process)


def entry() -> None:
    """The console script: `main`, and an interrupted command ends at once.

    After Ctrl-C, XLA's compiler threads may still be running; ending the
    process here rather than through the interpreter's shutdown keeps them from
    crashing it on the way out (seen as a segmentation fault instead of 130).
    """
    code = main()
    if code == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(code)


if __name__ == "__main__":
    entry()
