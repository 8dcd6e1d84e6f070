"""Smoke runs of the experiments (tiny sizes): they run, and print what they claim."""

import importlib
import json
import math
import os
import pathlib
import statistics
import subprocess
import sys

import numpy as np
import pytest

from tests.subprocesses import default_xla_level

ROOM = str(pathlib.Path(__file__).resolve().parents[1] / "configs" / "room.toml")


def load(name):
    return importlib.import_module(f"experiments.{name}")


@pytest.mark.slow
def test_time_vs_error_quick(tmp_path, capsys):
    load("time_vs_error").main(
        [ROOM, "--quick", "--repeats", "1", "--out", str(tmp_path), "--devices", "1"]
    )
    result = json.loads((tmp_path / "time_vs_error_room.json").read_text())
    assert len(result["points"]) == 3
    assert any(p["pareto"] for p in result["points"])
    assert result["points"][0]["varied"] == {}  # the defaults are a point of the sweep
    assert "defaults:" in capsys.readouterr().out
    assert all(p["de_mean"] > 0 and p["warm_s"] > 0 for p in result["points"])
    assert (tmp_path / "time_vs_error_room.png").stat().st_size > 1000


def test_bench_render_grad_small(tmp_path, capsys):
    # One case in its own subprocess, as `--grad` runs every case; `--devices
    # auto` reaches it, which sets its CPU up as the command line does.
    from spectralgrad.cli.devices import cpu_devices

    out_json = tmp_path / "grad.json"
    load("bench_render").main(
        [ROOM, "--grad", "--cases", "full", "--json", str(out_json), "--repeats", "1"]
        + ["--width", "24", "--height", "16", "--set", "render.texel_density=2"]
        + ["--devices", "auto"]
    )
    row = json.loads(out_json.read_text())["full"]
    assert row["image"] == "24x16"
    if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
        assert row["devices"] == cpu_devices()
    assert row["grad_first_s"] >= row["grad_compile_s"] > 0
    assert row["grad_compile_s"] > row["grad_trace_s"] + row["grad_lower_s"] > 0
    assert row["grad_warm_s"] > 0 and row["forward_warm_s"] > 0
    assert row["peak_rss_mib"] > 100 and row["grad_temp_mib"] > 0
    assert "grad_over_forward" in capsys.readouterr().out
    assert row["grad_options"] == "-"


def test_bench_render_grad_form_split_compiles_the_forward_and_reverse_apart(tmp_path, capsys):
    out_json = tmp_path / "grad.json"
    small = ["--width", "24", "--height", "16", "--set", "render.texel_density=2"]
    load("bench_render").main(
        [ROOM, "--grad", "--cases", "lightmap", "--json", str(out_json), "--repeats", "1"]
        + [*small, "--grad-form", "split", "--ops", "1"]
    )
    row = json.loads(out_json.read_text())["lightmap"]
    assert row["grad_form"] == "split" and "grad_compile_s" not in row
    assert row["grad_first_s"] > row["grad_warm_s"] > 0 and row["forward_warm_s"] > 0
    # a peak is a running maximum (from a large parent, the child's reads
    # as the parent's until it grows past it: `bench_memory.LAUNCHER`)
    assert row["peak_rss_mib"] >= row["peak_rss_forward_mib"] >= row["peak_rss_loaded_mib"] > 100
    # the profile names the programs' operations, not the runtime's calls
    ((name, ms),) = row["grad_ops"]
    assert ms > 0 and not name.startswith("CommonPjRt"), name
    assert "lightmap gradient:" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        load("bench_render").main([ROOM, "--grad", "--grad-form", "split", "--grad-option", "a=1"])
    assert e.value.code == 2 and "--grad-form one" in capsys.readouterr().err


def test_bench_render_grad_option_reaches_the_gradients_program(tmp_path, capsys):
    from experiments.bench_render import _compiler_options

    assert _compiler_options(["a=false", "b=3", "c=x=y"]) == {"a": False, "b": 3, "c": "x=y"}
    with pytest.raises(SystemExit, match="NAME=VALUE"):
        _compiler_options(["novalue"])
    out_json = tmp_path / "grad.json"
    options = ["--grad-option", "xla_cpu_use_fusion_emitters=false"]
    load("bench_render").main(
        [ROOM, "--grad", "--cases", "lightmap", "--json", str(out_json), "--repeats", "1"]
        + ["--width", "24", "--height", "16", "--set", "render.texel_density=2", *options]
        + ["--ops", "2"]
    )
    row = json.loads(out_json.read_text())["lightmap"]
    assert row["grad_options"] == "xla_cpu_use_fusion_emitters=false"
    # `--ops`: the gradient's costliest operations, in the JSON and after the table
    assert len(row["grad_ops"]) == 2 and all(ms > 0 for _, ms in row["grad_ops"])
    assert capsys.readouterr().out.count("lightmap gradient:") == 2
    assert row["grad_warm_s"] > 0 and row["peak_rss_mib"] > 100
    # XLA itself reads the option: one it does not know fails the compile
    with pytest.raises(subprocess.CalledProcessError):
        load("bench_render").main(
            [ROOM, "--grad", "--cases", "lightmap", "--repeats", "1", "--width", "24"]
            + ["--height", "16", "--grad-option", "xla_no_such_option=1"]
        )


def test_bench_render_small(tmp_path, capsys):
    out_json = tmp_path / "bench.json"
    load("bench_render").main(
        [
            ROOM,
            "--json",
            str(out_json),
            "--width",
            "32",
            "--height",
            "24",
            "--repeats",
            "1",
            "--set",
            "render.texel_density=4",
            "--set",
            "render.supersampling=1",
            "--breakdown",
            "--ops",
            "3",
        ]
    )
    out = capsys.readouterr().out
    rows = json.loads(out_json.read_text())
    for key in (
        "compile_s",
        "first_render_s",
        "warm_lightmap_s",
        "warm_camera_only_s",
        "peak_rss_mib",
        "warm_primary_nearest_hit_s",
        "warm_camera_without_specular_s",
    ):
        assert key in out  # the printed table
        value = rows[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0, (key, value)
    assert rows["warm_full_s"] == pytest.approx(
        rows["warm_lightmap_s"] + rows["warm_camera_only_s"]
    )
    assert rows["image"] == "32x24x1 spp" and rows["triangles"] > 0 and rows["texels"] > 0
    assert rows["devices"] == 1  # --devices 1, the default
    if sys.platform == "linux":  # per-thread CPU time from /proc/self/task
        assert rows["camera_wall_per_call_s"] > 0 and rows["camera_cpu_per_call_s"] > 0
        assert rows["camera_page_faults_per_call"] >= 0
        one, two = rows["camera_thread_1_cpu_per_call_s"], rows["camera_thread_2_cpu_per_call_s"]
        tick = 1 / os.sysconf("SC_CLK_TCK") / 20  # one clock tick over the 20 calls
        assert 0 <= two <= one <= rows["camera_cpu_per_call_s"] + tick
        assert rows["camera_thread_1_name"] and rows["camera_thread_2_name"]
    # --ops: the camera program's costliest operations, from a profiler trace
    ops = {k: v for k, v in rows.items() if k.startswith("op ")}
    assert len(ops) == 3 and all(v > 0 for v in ops.values()), ops
    assert not any(k.startswith(("op $", "op ThunkExecutor")) for k in ops), ops


@pytest.mark.slow
def test_bench_accel_small(capsys):
    load("bench_accel").main(
        ["--width", "32", "--height", "24", "--repeats", "1", "--subdivisions", "1"]
    )
    out = capsys.readouterr().out
    # Brute force and clusters give the same image, to float32 rounding: the brute
    # force camera finds its first hits by edge functions, clusters by Möller–Trumbore.
    rows = [
        line.split()
        for line in out.splitlines()
        if line.split()[:1] != [] and line.split()[0].isdigit()
    ]
    assert rows and all(float(r[-1]) < 1e-5 for r in rows), out


@pytest.mark.slow
def test_bench_beams_dark_bins(capsys):
    load("bench_beams").main(["--dark-bins", "--repeats", "1"])
    out = capsys.readouterr().out
    assert "1 of 34" in out and " 384 " in out  # the laser's bin, 96 rays x 4 samples
    assert "34 of 34" in out and " 13056 " in out
    assert "lightmaps on vs off: max difference" in out


@pytest.mark.slow
def test_stability_quick(tmp_path):
    rows = load("stability").main(["--quick", "--out", str(tmp_path)])
    assert len(rows) == 1
    for r in rows:  # just below the critical angle
        assert r["image_nonfinite"] == 0 and r["grad_nonfinite"] == 0
        assert r["f32_rel_error"] < 1e-3
        assert r["image_mean"] > 0


@pytest.mark.slow
def test_bench_devices_one_case(tmp_path, capsys):
    out_json = tmp_path / "devices.json"
    load("bench_devices").main(
        [
            "--cases",
            "prism lightmap+beams",
            "--rounds",
            "1",
            "--repeats",
            "1",
            "--json",
            str(out_json),
        ]
    )
    (row,) = json.loads(out_json.read_text())
    assert row["case"] == "prism lightmap+beams"
    assert row["one_device_ms"] > 0 and row["all_devices_ms"] > 0
    assert math.isclose(row["speedup"], row["one_device_ms"] / row["all_devices_ms"])
    assert "prism lightmap+beams" in capsys.readouterr().out


@pytest.mark.slow
def test_bench_devices_across_processes_one_case(tmp_path, capsys):
    """`--processes` runs each setting in a process of its own, as the
    command line starts it: one CPU device, or one per core."""
    from spectralgrad.cli.devices import cpu_devices

    out_json = tmp_path / "devices.json"
    load("bench_devices").main(
        ["--processes", "--cases", "prism lightmap+beams", "--rounds", "2", "--repeats", "1"]
        + ["--json", str(out_json)]
    )
    (row,) = json.loads(out_json.read_text())
    assert row["processes"] is True and row["devices"] == cpu_devices()
    assert len(row["one_device_rounds_ms"]) == len(row["all_devices_rounds_ms"]) == 2
    assert row["one_device_ms"] == statistics.median(row["one_device_rounds_ms"])
    assert math.isclose(row["speedup"], row["one_device_ms"] / row["all_devices_ms"])
    assert "one process per setting and round" in capsys.readouterr().out


def test_peak_rss_is_the_commands_own_not_its_parents():
    """A process's peak RSS counts its parent's memory up to `exec`: measured
    from a process holding 1 GiB (as a pytest worker holds up to 4 GiB), a
    small command's peak must still read as its own."""
    from experiments import bench_memory

    held = np.ones(2**27)  # 1 GiB, touched
    code, peak = bench_memory.peak_rss([sys.executable, "-c", "pass"])
    assert code == 0 and 1 < peak < 100, peak
    code, _ = bench_memory.peak_rss([sys.executable, "-c", "raise SystemExit(3)"])
    assert code == 3
    del held


@pytest.fixture
def default_level(monkeypatch):
    """The measured processes compile at XLA's default level, as a user's do:
    at the suite's level 0 a fit's compile peaks lower (2024 MiB against an
    estimate of 4164 in one run)."""
    monkeypatch.setenv("XLA_FLAGS", default_xla_level(dict(os.environ))["XLA_FLAGS"])


@pytest.mark.usefixtures("default_level")
@pytest.mark.parametrize(
    "config, bound", [("configs/fit_dispersion.toml", 2.5), ("configs/fit_highlight.toml", 3.25)]
)
def test_estimated_fit_memory_is_above_a_real_fit(config, bound):
    """`fit`'s memory check against the peak RSS of `spectralgrad fit`
    (`experiments/bench_memory.py --fit`), for the fit config with the
    largest peak per estimated byte (the prism's beams, Levenberg-Marquardt,
    two stages) and for the smallest (one pinhole render of 32 x 32), whose
    estimate rests on the lower floor of pinhole fits without beams. The
    estimate must stay above the peak; the upper bounds allow for the peak's
    spread between hosts and runs, which is the compiler's: `fit_dispersion`
    3371 to 3454 MiB on a 2-core Xeon (2026-12-18), 2035 to 2613 MiB on a
    2-core EPYC (2026-12-25), against an estimate of 4164 on both;
    `fit_highlight` 994 and 760 MiB there against 2076 (with one floor for
    every fit, 3632: 3.65 and 4.75 times the peak)."""
    from experiments import bench_memory

    estimate, peak, code = bench_memory.measure_fit(config)
    assert code == 0 and peak > 500, (estimate, peak, code)
    assert peak < estimate < bound * peak, (estimate, peak)


@pytest.mark.usefixtures("default_level")
@pytest.mark.parametrize("devices", ["1", "4"])
def test_estimated_peak_memory_is_above_a_real_render(devices):
    """`info`'s estimate against the peak RSS of `spectralgrad render` on a
    fresh compile (`experiments/bench_memory.py`), for the room at 40 texels
    per unit, where the lit textures' arrays are most of the peak above the
    runtime, on one CPU device and on four (each holding its own copy of the
    replicated arrays): an estimate below the real peak would let
    `check_memory` pass a render that runs out of memory, and one far above it
    refuses renders that fit."""
    from experiments import bench_memory

    estimate, peak, code = bench_memory.measure(
        "configs/room.toml",
        ["--set", "render.texel_density=40"],
        {"SPECTRALGRAD_CPU_DEVICES": devices},
    )
    assert code == 0 and peak > 500, (estimate, peak, code)
    assert peak < estimate < 2 * peak, (devices, estimate, peak)
