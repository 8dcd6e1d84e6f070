"""The `spectralgrad` command.

    spectralgrad render CONFIG -o OUT [--set KEY=VALUE ...] [--width W] [--height H] [--quiet]
    spectralgrad info CONFIG [--set KEY=VALUE ...]
    spectralgrad trace CONFIG -o paths.json [--set KEY=VALUE ...]
    spectralgrad aim CONFIG --beam NAME --object PRISM [--wavelength NM]
    spectralgrad fit FIT_CONFIG -o DIR [--set KEY=VALUE ...] [--solver NAME] [--max-steps N]

Every problem with the input prints one line naming the key or file and the
value, and exits with code 2. Outputs are written atomically.
"""

from __future__ import annotations

import argparse
import os
import sys

from .errors import ConfigError

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spectralgrad", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("config", help="scene config (TOML)")
        sp.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a config value by its dotted path; VALUE is TOML",
        )
        sp.add_argument("--quiet", action="store_true", help="no progress output")

    r = sub.add_parser("render", help="render a scene to PNG, EXR or NPY")
    common(r)
    r.add_argument("-o", "--output", required=True, help="output image (.png, .exr, .npy)")
    r.add_argument("--width", type=int, help="image width (overrides render.width)")
    r.add_argument("--height", type=int, help="image height (overrides render.height)")
    i = sub.add_parser("info", help="print a scene's structure and which passes run")
    common(i)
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
    common(f)
    f.add_argument("-o", "--output", required=True, help="output directory (result.json, fit.png)")
    f.add_argument("--solver", help="override the fit config's solver.name")
    f.add_argument("--max-steps", type=int, help="override the fit config's solver.max_steps")
    return p


def _overrides(args) -> list:
    from .scene import parse_assignment

    out = [parse_assignment(text) for text in args.set]
    for key in ("width", "height"):
        value = getattr(args, key, None)
        if value is not None:
            out.append((f"render.{key}", value))
    return out


def _render(args) -> int:
    from . import io
    from .checks import check_scene
    from .progress import Progress
    from .renderer import render
    from .scene import load_scene

    progress = Progress(args.quiet)
    out = io.check_output_path(args.output)
    with progress.step(f"loading {args.config}"):
        scene = load_scene(args.config, _overrides(args))
    with progress.step("checking for light lost silently"):
        check_scene(scene)
    with progress.step("rendering (compiles on first use)"):
        image = render(scene)
        image.block_until_ready()
    with progress.step(f"writing {out}"):
        io.write_image(out, image)
    return 0


def _info(args) -> int:
    import warnings

    from .checks import SceneWarning, check_scene
    from .scene import describe, load_scene

    with warnings.catch_warnings():  # listed below instead
        warnings.simplefilter("ignore", SceneWarning)
        scene = load_scene(args.config, _overrides(args))
        found = check_scene(scene, warn=False)
    print(describe(scene))
    print(
        "warnings:" + "".join(f"\n  {message}" for _, message in found)
        if found
        else "warnings: none"
    )
    return 0


def _trace(args) -> int:
    from . import io
    from .progress import Progress
    from .scene import load_scene
    from .trace import trace_paths, write_paths

    progress = Progress(args.quiet)
    out = io.check_output_path(args.output, formats=(".json",))
    with progress.step(f"loading {args.config}"):
        scene = load_scene(args.config, _overrides(args))
    if not scene.structure.optics.beam_names:
        raise ConfigError("beams", "the scene has no beam source to trace")
    with progress.step("tracing beams"):
        paths = trace_paths(scene)
    with progress.step(f"writing {out} ({len(paths['paths'])} paths)"):
        try:
            write_paths(out, paths)
        except OSError as e:
            raise ConfigError(str(out), f"cannot write: {e.strerror or e}") from None
    return 0


def _aim(args) -> int:
    from .aim import aim_lines
    from .scene import load_scene

    scene = load_scene(args.config, _overrides(args))
    print(aim_lines(scene, args.beam, args.object, args.wavelength))
    return 0


def _fit(args) -> int:
    from .fitcli import run_fit

    return run_fit(args, _overrides(args))


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from .cache import enable_compilation_cache

    enable_compilation_cache()
    import warnings

    from .checks import show_one_line

    warnings.showwarning = show_one_line  # a SceneWarning is one line on stderr
    try:
        if args.command == "render":
            return _render(args)
        if args.command == "trace":
            return _trace(args)
        if args.command == "fit":
            return _fit(args)
        if args.command == "aim":
            return _aim(args)
        return _info(args)
    except ConfigError as e:
        print(f"spectralgrad: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("spectralgrad: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: say so in one line unless debugging
        if os.environ.get("SPECTRALGRAD_DEBUG"):
            raise
        print(
            f"spectralgrad: internal error: {type(e).__name__}: {e} "
            "(set SPECTRALGRAD_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
