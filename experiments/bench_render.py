"""Render time of a scene: compile, first call, warm, camera-only, peak memory.

    .venv/bin/python -m experiments.bench_render configs/room.toml --width 640 --height 480

Prints one table; `--json FILE` also writes the numbers. Times are wall-clock
on the host it runs on, whose speed may drift with other work, so compare
numbers from the same run.

`--ops N` adds the N operations of the compiled camera pass that take the most
time per call, from a JAX profiler trace; with `--grad`, those of each case's
gradient, printed after the table.

`--grad` measures `jax.grad` of an image loss instead, per pass (the lightmap
pass alone, the camera pass over fixed lit textures, and end to end), each in
a fresh subprocess so that its peak RSS is its own:

    .venv/bin/python -m experiments.bench_render configs/room.toml --grad

`--grad-option NAME=VALUE` compiles the gradient's program (not the forward
it is compared with) with an XLA option, such as
`xla_cpu_use_fusion_emitters=false` (docs/gradients.md).

`--grad-form` chooses how the gradient is compiled: `one` (the default),
`jax.jit(jax.grad(loss))`, one program with the forward pass, its
recomputation and the reverse pass; `split`, `jax.grad(loss)` of a loss that
calls the jitted forward, as `jax.grad` of `sg.make_renderer(scene)` does:
JAX compiles the forward pass with the values the reverse pass needs, and
the reverse pass, as two programs on the first call, which is timed whole
(`grad_first_s`) and up to the forward program (`grad_first_forward_s`).

It runs on one CPU device unless `--devices auto`, which shows the CPU as one
device per core, as the command line does, so that the shipped
`render.devices = "auto"` splits each pass as a user's render does; the
`devices` row says how many there were.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import subprocess
import sys
import time

import jax

from experiments.timing import warm_time
from spectralgrad.cli.devices import show_cpu_devices


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", default="configs/room.toml")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json")
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="also time the camera pass's nearest hit alone and the pass without specular",
    )
    p.add_argument(
        "--ops",
        type=int,
        default=0,
        metavar="N",
        help="also print the N operations of the compiled camera pass that take the most time"
        " per call (from a JAX profiler trace of 10 warm calls)",
    )
    p.add_argument(
        "--grad",
        action="store_true",
        help="time and measure the gradient of an image loss per pass (lightmap, camera, full)",
    )
    p.add_argument(
        "--cases", default=",".join(GRAD_CASES), help="with --grad: which of lightmap,camera,full"
    )
    p.add_argument(
        "--devices",
        choices=("1", "auto"),
        default="1",
        help="CPU devices: one (default), or one per core as the command line sets them up",
    )
    p.add_argument(
        "--grad-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="with --grad: an XLA compiler option for the gradient's program alone (repeatable),"
        " e.g. xla_cpu_use_fusion_emitters=false; the forward keeps XLA's defaults",
    )
    p.add_argument(
        "--grad-form",
        choices=GRAD_FORMS,
        default="one",
        help="with --grad: one program, jax.jit(jax.grad(loss)) (default), or split:"
        " jax.grad of a loss over the jitted forward, two programs",
    )
    p.add_argument("--grad-case", choices=GRAD_CASES, help=argparse.SUPPRESS)
    return p


def main(argv=None):
    parser = _parser()
    args = parser.parse_args(argv)
    if args.grad_option and args.grad_form != "one":
        parser.error("--grad-option compiles one program: it needs --grad-form one")
    # Before JAX starts: with `--devices auto`, `render.devices = "auto"`
    # splits the passes as on the command line (`cli.devices`); `--grad`
    # passes the flag on to its subprocesses with the rest of the arguments.
    show_cpu_devices(None if args.devices == "auto" else 1)
    if args.grad_case:
        return grad_case(args)
    if args.grad:
        return grad_table(args, argv if argv is not None else sys.argv[1:])
    rows = render_times(args)
    width = max(map(len, rows))
    for k, v in rows.items():
        print(f"{k:<{width}}  {v:.4g}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


def render_times(args) -> dict:
    """Import, load, compile, first-call and warm times of the render, and peak memory."""
    t0 = time.perf_counter()
    import spectralgrad as sg
    from spectralgrad.config.paths import parse_assignment
    from spectralgrad.passes import compose as renderer

    t_import = time.perf_counter() - t0
    overrides = [parse_assignment(s) for s in args.set]
    if args.width:
        overrides.append(("render.width", args.width))
    if args.height:
        overrides.append(("render.height", args.height))
    t0 = time.perf_counter()
    scene = sg.load_scene(args.config, overrides)
    t_load = time.perf_counter() - t0
    st, data, params = scene.structure, scene.data, scene.params

    # Compile time alone (ahead of time), then the first call of the cached path.
    t0 = time.perf_counter()
    renderer.lightmap_jit.lower(st, data, params).compile()
    lm_shape = jax.eval_shape(functools.partial(renderer.lightmap_pass, st), data, params)
    renderer.camera_jit.lower(st, data, params, lm_shape).compile()
    t_compile = time.perf_counter() - t0

    t0 = time.perf_counter()
    sg.render(scene).block_until_ready()
    t_first = time.perf_counter() - t0

    def timed(fn):
        return warm_time(fn, args.repeats, warmup=False)

    t_lightmap = timed(lambda: renderer.lightmap_jit(st, data, params))
    lightmap = renderer.lightmap_jit(st, data, params)
    t_camera = timed(lambda: renderer.camera_jit(st, data, params, lightmap))
    t_full = t_lightmap + t_camera
    peak = _peak_rss_mib()

    rows = {
        "config": args.config,
        "devices": len(jax.devices()),
        "image": f"{st.width}x{st.height}x{st.supersampling**2} spp",
        "triangles": st.triangle_count,
        "texels": st.texel_count,
        "bins": st.grid.bins,
        "import_s": t_import,
        "load_s": t_load,
        "compile_s": t_compile,
        "first_render_s": t_first,
        "warm_lightmap_s": t_lightmap,
        "warm_camera_only_s": t_camera,
        "warm_full_s": t_full,
        "peak_rss_mib": peak,
    }
    camera = functools.partial(renderer.camera_jit, st, data, params, lightmap)
    if args.breakdown:
        rows.update(breakdown(st, data, params, lightmap, timed))
        rows.update(camera_threads(camera))
    if args.ops:
        for name, ms in costliest_ops(camera, args.ops):
            rows[f"op {name} ms"] = ms
    return rows


def breakdown(st, data, params, lightmap, timed) -> dict:
    """Camera-only time split: primary nearest hits alone, and the pass with
    every material's specular switched off (so texture lookup and filtering);
    with pixel shadows, the lightmap pass's near-edge flags alone
    (`lightmap.near_edge`), and with adaptive supersampling too, the test of
    which shadow-edge pixels it supersamples alone
    (`camera._shadow_crossings`)."""
    import dataclasses

    import jax.numpy as jnp

    from spectralgrad.geometry.world import build_world
    from spectralgrad.passes import camera
    from spectralgrad.passes import compose as renderer
    from spectralgrad.rays import raycast

    @jax.jit
    def nearest(data, params):
        # The camera's own primary-hit kernel: edge functions unless the scene
        # uses cluster culling (see camera.shade).
        world = build_world(st, data, params)
        cam = params["camera"]
        x, y, basis = camera.image_plane(st.width, st.height, st.supersampling, cam)
        o, d = camera.generate_rays(st.width, st.height, st.supersampling, cam)

        def one(args):
            o, d, x, y = args
            plane = (cam["position"], basis, x, y)
            return camera.first_hit(st, data, world, o, d, plane).t

        return jnp.sum(raycast.chunked_map(one, (o, d, x, y), st.chunk))

    plain = dataclasses.replace(
        st, material_has_specular=tuple(False for _ in st.material_has_specular)
    )
    no_spec = jax.jit(lambda d, p, lm: renderer.camera_only(plain, d, p, lm))
    jax.block_until_ready(nearest(data, params))
    jax.block_until_ready(no_spec(data, params, lightmap))
    rows = {
        "warm_primary_nearest_hit_s": timed(lambda: nearest(data, params)),
        "warm_camera_without_specular_s": timed(lambda: no_spec(data, params, lightmap)),
    }
    if st.pixel_shadows:
        from spectralgrad.passes.devices import on_devices
        from spectralgrad.passes.lightmap import near_edge

        # Inside the devices' split, as the lightmap pass runs it.
        edges = jax.jit(on_devices(lambda d, v: near_edge(d, v, st.devices), st.devices))
        visibility = lightmap.visibility
        jax.block_until_ready(edges(data, visibility))
        rows["warm_near_edge_s"] = timed(lambda: edges(data, visibility))
    if st.adaptive_supersampling and st.pixel_shadows:
        rows.update(pixel_counts(st, data, params, lightmap))
        rows["warm_shadow_crossings_s"] = shadow_crossings_time(st, data, params, lightmap, timed)
    return rows


def shadow_crossings_time(st, data, params, lightmap, timed) -> float:
    """Warm seconds of `camera._shadow_crossings` alone, on the first loop's
    hits and shadow-edge flags (computed once, outside the timing)."""
    from spectralgrad.passes import camera
    from spectralgrad.passes import compose as renderer
    from spectralgrad.passes.devices import on_devices
    from spectralgrad.passes.tiles import DEFAULT_TILING as tiling

    tiles = camera.Tiles(st.width, st.height, tiling.tile)

    @jax.jit
    @functools.partial(on_devices, count=st.devices)
    def first(data, params, lightmap):
        world, folded = renderer.prepare(st, data, params)
        return camera._first_loop(st, data, params, world, lightmap, folded, tiling, 1, False)[2]

    @jax.jit
    @functools.partial(on_devices, count=st.devices)
    def crossings(data, params, lightmap, hit, flag):
        world, folded = renderer.prepare(st, data, params)
        f = camera._frame(st, data, params, world, lightmap, folded)
        return camera._shadow_crossings(f, tiles, hit, flag, tiling.sparse_block_rays)

    hit, flag = first(data, params, lightmap)
    jax.block_until_ready(crossings(data, params, lightmap, hit, flag))
    return timed(lambda: crossings(data, params, lightmap, hit, flag))


def camera_threads(run, calls: int = 20) -> dict:
    """Wall and CPU seconds and page faults per warm call of `run` (the
    camera-only pass; the mean of `calls`), and the CPU seconds of its two
    busiest threads (Linux's per-thread counters; nothing elsewhere): which
    threads do the work, how much, and how much of it is mapping memory."""
    jax.block_until_ready(run())
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    before, cpu, wall = _thread_cpu(), time.process_time(), time.perf_counter()
    for _ in range(calls):
        jax.block_until_ready(run())
    wall, cpu, after = time.perf_counter() - wall, time.process_time() - cpu, _thread_cpu()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults
    if not after:
        return {}
    used = sorted(
        ((t - before.get(k, (name, 0.0))[1], name) for k, (name, t) in after.items()),
        reverse=True,
    )
    rows = {
        "camera_wall_per_call_s": wall / calls,
        "camera_cpu_per_call_s": cpu / calls,
        # pages first touched per call: memory the allocator handed back to
        # the system and mapped again
        "camera_page_faults_per_call": faults / calls,
    }
    for i, (t, name) in enumerate(used[:2]):
        rows[f"camera_thread_{i + 1}_cpu_per_call_s"] = t / calls
        rows[f"camera_thread_{i + 1}_name"] = name
    return rows


# Profiler events that are not the program's own operations: Python frames
# ($...), the executor, and the runtime around each program's call.
RUNTIME_EVENTS = ("$", "ThunkExecutor", "PjitFunction", "CommonPjRtLoadedExecutable")


def costliest_ops(run, count: int, calls: int = 10) -> list[tuple[str, float]]:
    """The `count` operations of XLA's compiled program that take the most
    time per call of `run`, as `(name, ms)`: from a JAX profiler trace of
    `calls` warm calls, the events of the host's plane by name (loops and
    conditionals include the operations they run)."""
    import collections
    import glob
    import tempfile

    jax.block_until_ready(run())
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(calls):
                jax.block_until_ready(run())
        (path,) = glob.glob(f"{d}/**/*.xplane.pb", recursive=True)
        profile = jax.profiler.ProfileData.from_file(path)
    total = collections.Counter()
    for plane in profile.planes:
        for line in plane.lines:
            for event in line.events:
                if not event.name.startswith(RUNTIME_EVENTS):
                    total[event.name] += event.duration_ns
    return [(name, ns / 1e6 / calls) for name, ns in total.most_common(count)]


def _thread_cpu() -> dict:
    """{thread id: (name, user + system CPU seconds)} of this process ({} off Linux)."""
    out = {}
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return out
    tick = os.sysconf("SC_CLK_TCK")
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
        except OSError:  # the thread has ended
            continue
        out[tid] = (name, (int(fields[11]) + int(fields[12])) / tick)  # utime, stime
    return out


def pixel_counts(st, data, params, lightmap) -> dict:
    """What the adaptive pinhole pass supersamples (`camera._pinhole_pass`):
    the shadow-edge pixels, those of them supersampled
    (`camera._shadow_crossings`), the geometric-edge pixels, and every pixel
    of its second loop."""
    import jax.numpy as jnp

    from spectralgrad.passes import camera
    from spectralgrad.passes import compose as renderer
    from spectralgrad.passes.devices import on_devices
    from spectralgrad.passes.tiles import DEFAULT_TILING as tiling

    # Wholly on the devices, as the camera pass runs (`passes.devices`): the
    # frame's tables built outside the split and read inside it would be
    # arrays of another mesh.
    @jax.jit
    @functools.partial(on_devices, count=st.devices)
    def counts(data, params, lightmap):
        world, folded = renderer.prepare(st, data, params)
        tiles, _, (hit, flag) = camera._first_loop(
            st, data, params, world, lightmap, folded, tiling, 1, False
        )
        f = camera._frame(st, data, params, world, lightmap, folded)
        kept = camera._shadow_crossings(f, tiles, hit, flag, tiling.sparse_block_rays)
        order = camera._ZOrder(tiles)

        def second_loop(shadows):  # slot order -> (H, W)
            slots = camera._refined_pixels(st, data, params, world, tiles, order, hit, shadows)
            return tiles.to_grid(slots.reshape(-1, tiles.per)[order.z_of].reshape(-1))

        geometric = second_loop(jnp.zeros_like(flag))
        return {
            "shadow_edge_pixels": tiles.to_grid(flag).sum(),
            "supersampled_shadow_edge_pixels": tiles.to_grid(kept).sum(),
            "geometric_edge_pixels": geometric.sum(),
            "second_loop_pixels": second_loop(kept).sum(),
        }

    return {k: int(v) for k, v in counts(data, params, lightmap).items()}


GRAD_CASES = ("lightmap", "camera", "full")
GRAD_FORMS = ("one", "split")


def grad_table(args, argv) -> None:
    """Run each gradient case in its own subprocess; print one table."""
    rest = [a for a in argv if a not in ("--grad",)]
    for flag in ("--json", "--cases"):  # the table's options, not the cases'
        if flag in rest:
            i = rest.index(flag)
            del rest[i : i + 2]
    cases = [c for c in GRAD_CASES if c in args.cases.split(",")]
    results = {}
    for case in cases:
        out = subprocess.run(
            [sys.executable, "-m", "experiments.bench_render", *rest, "--grad-case", case],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        results[case] = json.loads(out.strip().splitlines()[-1])
    keys = [k for k in results[cases[-1]] if k != "grad_ops"]  # ops: after the table
    width = max(map(len, keys))
    print(f"{'':<{width}}  " + "  ".join(f"{c:>10}" for c in cases))
    for k in keys:
        cells = [results[c].get(k) for c in cases]
        text = [f"{v:>10.4g}" if isinstance(v, float) else f"{v!s:>10}" for v in cells]
        print(f"{k:<{width}}  " + "  ".join(text))
    for case in cases:
        for name, ms in results[case].get("grad_ops", []):
            print(f"{case} gradient: {ms:8.2f} ms  {name}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


def grad_case(args) -> None:
    """One gradient case: compile time, first call, warm gradient and warm
    forward, peak RSS of this process; one JSON line on stdout."""
    import jax.numpy as jnp
    import numpy as np

    import spectralgrad as sg
    from spectralgrad.config.paths import parse_assignment
    from spectralgrad.passes import compose as renderer

    overrides = [parse_assignment(s) for s in args.set]
    if args.width:
        overrides.append(("render.width", args.width))
    if args.height:
        overrides.append(("render.height", args.height))
    scene = sg.load_scene(args.config, overrides)
    st, data, params = scene.structure, scene.data, scene.params
    rng = np.random.default_rng(0)
    # Data, weights and lit textures are arguments, as a fit passes them
    # (`fit.residuals`): closed over, they would be constants of the program,
    # which XLA compiles with them (slower), and which is not what a fit runs.
    fixed = None
    if args.grad_case == "lightmap":
        shape = jax.eval_shape(functools.partial(renderer.lightmap_pass, st), data, params)
        w = jnp.asarray(rng.uniform(0.5, 1.5, shape.xyz.shape), shape.xyz.dtype)

        def forward(p, data, fixed):
            return renderer.lightmap_pass(st, data, p).xyz

    else:
        w = jnp.asarray(
            rng.uniform(0.5, 1.5, (st.height, st.width, 3)), params["camera"]["fov"].dtype
        )
        if args.grad_case == "camera":
            fixed = renderer.lightmap_jit(st, data, params)

            def forward(p, data, fixed):
                return renderer.camera_only(st, data, p, fixed)

        else:

            def forward(p, data, fixed):
                return renderer.render_image(st, data, p)

    def loss_of(forward):
        return lambda p, data, fixed, w: jnp.sum(w * forward(p, data, fixed) ** 2)

    fwd = jax.jit(forward)
    inputs = (params, data, fixed, w)
    jax.block_until_ready(inputs)
    rss_loaded = _peak_rss_mib()
    if args.grad_form == "split":
        grad, first, memory = _split_gradient(loss_of(fwd), inputs)
    else:
        grad, first, memory = _one_program_gradient(loss_of(forward), inputs, args.grad_option)
    grad_warm = warm_time(grad, args.repeats, warmup=False)
    peak = _peak_rss_mib()
    forward_warm = warm_time(lambda: fwd(params, data, fixed), args.repeats)
    row = {
        "image": f"{st.width}x{st.height}",
        "devices": len(jax.devices()),
        "grad_form": args.grad_form,
        "grad_options": " ".join(args.grad_option) or "-",  # --grad-option
        **first,
        "grad_warm_s": grad_warm,
        "forward_warm_s": forward_warm,
        "grad_over_forward": grad_warm / forward_warm,
        "peak_rss_mib": peak,
        # The peak up to loading the scene and its inputs, then at a later
        # phase of the first gradient: which phase the peak is in.
        "peak_rss_loaded_mib": rss_loaded,
        **memory,
    }
    if args.ops:
        row["grad_ops"] = costliest_ops(grad, args.ops)
    print(json.dumps(row))


def _one_program_gradient(loss, inputs, options):
    """`jax.jit(jax.grad(loss))` compiled ahead of its first call:
    `(gradient, first call's times, memory after compiling)`."""
    grad = jax.jit(jax.grad(loss), compiler_options=_compiler_options(options) or None)
    t0, c0 = time.perf_counter(), time.process_time()
    traced = grad.trace(*inputs)
    t_trace = time.perf_counter() - t0
    lowered = traced.lower()
    t_lower = time.perf_counter() - t0 - t_trace
    compiled = lowered.compile()
    t_compile, c_compile = time.perf_counter() - t0, time.process_time() - c0
    rss_compiled = _peak_rss_mib()
    rss_held = _resident_mib(trim=True)
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*inputs))
    t_first = time.perf_counter() - t0
    first = {
        "grad_compile_s": t_compile,  # tracing, lowering and XLA's compile
        "grad_compile_cpu_s": c_compile,  # less sensitive to other load on the host
        "grad_trace_s": t_trace,  # JAX's trace of the gradient (Python)
        "grad_lower_s": t_lower,  # the jaxpr to StableHLO
        "grad_first_call_s": t_first,
        "grad_first_s": t_compile + t_first,  # compile and first call: a fit's first gradient
    }
    memory = {
        "peak_rss_compiled_mib": rss_compiled,  # compiled, before its first call
        # Resident right after compiling, once the allocator has returned
        # what it freed (glibc's `malloc_trim`): what the compiled gradient holds.
        "rss_after_compile_mib": rss_held,
        # XLA's own count of the gradient's temporary buffers, for comparison with the peak
        "grad_temp_mib": _temp_mib(compiled),
    }
    return (lambda: compiled(*inputs)), first, memory


def _split_gradient(loss, inputs):
    """`jax.grad` of a `loss` that calls a jitted forward, which JAX compiles
    as two programs on its first call: `(gradient, first call's times, memory
    after the forward program)`."""
    import jax.numpy as jnp

    params, *rest = inputs

    def forward_part():  # as `jax.grad` runs it: the loss and its pullback
        return jax.vjp(lambda p: loss(p, *rest), params)

    def grad():
        value, pullback = forward_part()
        return pullback(jnp.ones_like(value))[0]

    t0, c0 = time.perf_counter(), time.process_time()
    value, pullback = forward_part()
    jax.block_until_ready(value)
    t_forward = time.perf_counter() - t0
    rss_forward = _peak_rss_mib()
    jax.block_until_ready(pullback(jnp.ones_like(value)))
    t_first, c_first = time.perf_counter() - t0, time.process_time() - c0
    first = {
        # the first call: tracing, both programs' compiles and their first runs
        "grad_first_s": t_first,
        "grad_first_cpu_s": c_first,
        # of which the forward program's compile and first run
        "grad_first_forward_s": t_forward,
    }
    memory = {
        # once the forward program is compiled and has run, before the reverse
        # pass's program is compiled: which of the two holds the peak
        "peak_rss_forward_mib": rss_forward,
        "rss_after_first_mib": _resident_mib(trim=True),
    }
    return grad, first, memory


def _compiler_options(pairs) -> dict:
    """`NAME=VALUE` strings as XLA compiler options: true/false as booleans,
    integers as integers, anything else as the string."""
    options = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise SystemExit(f"--grad-option: expected NAME=VALUE, got {pair!r}")
        if value.lower() in ("true", "false"):
            options[name] = value.lower() == "true"
        else:
            try:
                options[name] = int(value)
            except ValueError:
                options[name] = value
    return options


def _peak_rss_mib() -> float:
    """This process's peak resident memory so far, in MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB


def _resident_mib(trim: bool = False) -> float | None:
    """This process's resident memory now, in MiB (None off Linux); with
    `trim`, after asking glibc to return freed memory to the system."""
    if trim:
        try:
            import ctypes
            import gc

            gc.collect()
            ctypes.CDLL("libc.so.6").malloc_trim(0)
        except (OSError, AttributeError):  # not glibc
            pass
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024  # KiB -> MiB
    except OSError:
        pass
    return None


def _temp_mib(compiled):
    """The compiled program's temporary buffers in MiB (None where the backend does not say)."""
    try:
        return compiled.memory_analysis().temp_size_in_bytes / 2**20
    except Exception:  # backends without a memory analysis
        return None


if __name__ == "__main__":
    main()
