"""A property-based fuzz of the command line's front door.

Random scene configs (valid ones, and ones with wrong types, out-of-range,
non-finite, missing, unknown or huge values) and random `--set`s go through
`spectralgrad info` and `spectralgrad render` in-process. Whatever the input:
no traceback, exit 0 or 2 (2 with one line naming the problem), no output file
and no stray temporary file unless the render succeeded, and a config whose
estimated peak memory exceeds the limit is refused with the estimate.

`make test` runs a bounded number of cases; `SPECTRALGRAD_FUZZ_EXAMPLES=N`
runs N (the longer run in docs/front-door.md).
"""

import contextlib
import io
import json
import math
import os
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spectralgrad.cli import main as cli
from spectralgrad.config import schema

EXAMPLES = int(os.environ.get("SPECTRALGRAD_FUZZ_EXAMPLES", "30"))
# `make test`'s cases are the same on every run (hypothesis derandomised), so
# that a failure replays and the time repeats: a valid case renders to the
# end, and its cost depends on the sizes drawn (the fuzz took 9 s in one run of
# the suite and 120 s in another, 2026-12-24). A run that sets the count
# explores new cases each time.
RANDOM = "SPECTRALGRAD_FUZZ_EXAMPLES" in os.environ
# Renders that pass validation compile a new program each (seconds): only the
# first few are run to the end; every invalid one is.
VALID_RENDERS = int(os.environ.get("SPECTRALGRAD_FUZZ_RENDERS", "2"))
MEMORY_GIB = 2.0  # SPECTRALGRAD_MAX_MEMORY for the cases: a shared machine stays safe

BASE = {
    "wavelengths": {"bins": 4},
    "render": {"width": 4, "height": 3, "texel_density": 1.0},
    "camera": {"position": [0.0, 6.0, 0.1], "look_at": [0.0, 0.0, 0.0]},
    "lights": {"lamp": {"position": [0.0, 3.0, 0.0], "intensity": 20.0}},
    "materials": {"grey": {"diffuse": 0.5}},
    "objects": {"floor": {"type": "quad", "scale": 4.0, "material": "grey"}},
}

KEYS = (
    [(f"{s}.{k}", f) for s, fields in schema.SECTIONS.items() for k, f in fields.items()]
    + [(f"lights.lamp.{k}", f) for k, f in schema.LIGHT.items()]
    + [(f"materials.grey.{k}", f) for k, f in schema.MATERIAL.items()]
    + [(f"objects.floor.{k}", f) for k, f in schema.OBJECT.items()]
    + [(f"beams.sun.{k}", f) for k, f in schema.BEAM.items()]
)
NAMES = st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8)
FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 0.5, 1.0, 2.0, 179.9, 1e6, 1e30, -1e-9]),
)
INTS = st.one_of(
    st.integers(-5, 70), st.sampled_from([0, 1, 2, 4096, 1 << 20, 1 << 24, 1 << 40, 16384])
)
SCALARS = st.one_of(FLOATS, INTS, st.booleans(), NAMES, st.sampled_from(["D65", "auto", "A"]))
VALUES = st.one_of(
    SCALARS,
    st.lists(st.one_of(FLOATS, INTS), max_size=4),
    st.dictionaries(NAMES, SCALARS, max_size=3),
)


def _good_value(field):
    """A value of the field's own kind, in or out of its bounds."""
    kind = field.kind
    if kind in ("int",):
        return INTS
    if kind in ("float", "auto_float"):
        return FLOATS
    if kind in ("vec3", "scale"):
        return st.lists(FLOATS, min_size=3, max_size=3)
    if kind == "choice":
        return st.sampled_from(field.choices)
    if kind == "bool":
        return st.booleans()
    return VALUES


@st.composite
def edits(draw):
    """One change to the base config: (kind, dotted key, value)."""
    kind = draw(st.sampled_from(["typed", "any", "delete", "unknown", "beam"]))
    key, field = draw(st.sampled_from(KEYS))
    if kind == "typed":
        return ("set", key, draw(_good_value(field)))
    if kind == "any":
        return ("set", key, draw(VALUES))
    if kind == "delete":
        return ("delete", draw(st.sampled_from(_paths(BASE))), None)
    if kind == "beam":
        beam = {"position": [-2.0, 1.0, 0.0], "target": [0.0, 0.0, 0.0], "rays": draw(INTS)}
        return ("set", "beams.sun", beam)
    where = draw(st.sampled_from(["", "render.", "lights.lamp.", "objects.floor."]))
    return ("set", where + draw(NAMES), draw(VALUES))


def _paths(tree, prefix=""):
    out = []
    for k, v in tree.items():
        path = f"{prefix}{k}"
        out.append(path)
        if isinstance(v, dict):
            out += _paths(v, path + ".")
    return out


def _apply(cfg, edit):
    op, key, value = edit
    parts = key.split(".")
    node = cfg
    for p in parts[:-1]:
        if not isinstance(node.get(p), dict):
            node[p] = {}
        node = node[p]
    if op == "delete":
        node.pop(parts[-1], None)
    else:
        node[parts[-1]] = value
    return cfg


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"


def _toml(cfg: dict) -> str:
    return "\n".join(f"{k} = {_toml_value(v)}" for k, v in cfg.items()) + "\n"


_KEY_VALUE = st.tuples(st.sampled_from([k for k, _ in KEYS]), VALUES).map(
    lambda kv: f"{kv[0]}={_toml_value(kv[1])}"
)
_TYPO = st.tuples(st.sampled_from([k for k, _ in KEYS]), st.text("[]{}\"',.-+e0123456789 ")).map(
    lambda kv: f"{kv[0]}={kv[1]}"
)
SETS = st.one_of(
    _KEY_VALUE, _KEY_VALUE, _KEY_VALUE, _TYPO, st.text("abc.=[]{}\"'0123456789,-+e ", max_size=16)
)

_state = {"renders": 0, "cases": 0, "outcomes": {}}


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


def _check(code, err, argv):
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err and "internal error" not in err, (argv, err)
    if code == 0:
        _state["outcomes"]["exit 0"] = _state["outcomes"].get("exit 0", 0) + 1
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("spectralgrad: error: "), (argv, err)
        first = re.sub(r"\(got .*", "", lines[0])
        _state["outcomes"][first[:70]] = _state["outcomes"].get(first[:70], 0) + 1


@pytest.mark.slow
@settings(
    max_examples=EXAMPLES,
    derandomize=not RANDOM,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)
@given(changes=st.lists(edits(), max_size=3), sets=st.lists(SETS, max_size=1))
def test_the_front_door_never_breaks(changes, sets, tmp_path, monkeypatch):
    monkeypatch.setenv("SPECTRALGRAD_MAX_MEMORY", str(MEMORY_GIB))
    cfg = json.loads(json.dumps(BASE))
    for edit in changes:
        cfg = _apply(cfg, edit)
    case = _state["cases"] = _state["cases"] + 1
    folder = tmp_path / f"case{case}"
    folder.mkdir()
    path = folder / "scene.toml"
    path.write_text(_toml(cfg))
    set_args = [f"--set={s}" for s in sets]  # one argument, even for "-x=1"
    code, out, err = _run(["info", str(path), *set_args])
    _check(code, err, (cfg, sets))
    if code == 0:
        peak = re.search(r"estimated peak memory: (\d+) MiB", out)
        assert peak, out
        too_big = int(peak.group(1)) > MEMORY_GIB * 1024
        if not too_big and _state["renders"] >= VALID_RENDERS:
            return
        _state["renders"] += not too_big
    target = folder / "x.npy"
    code, _, err = _run(["render", str(path), "-o", str(target), *set_args])
    _check(code, err, (cfg, sets))
    if code == 0:
        assert target.exists()
    else:
        assert not target.exists()
        if "estimated peak memory" in err:
            assert re.search(r"memory of this scene, [\d.]+ GiB, is more than", err)
    assert sorted(p.name for p in folder.iterdir()) in (["scene.toml"], ["scene.toml", "x.npy"])


def test_zz_report_fuzz_outcomes():
    """Print what the fuzz met (`pytest -s` shows it; the long run's count goes in
    the docs), and check that it met something: every case ran `info` and counted
    its outcome, and the unchanged base config (the simplest case) exits 0. Only
    where the fuzz ran in this process (not on another pytest-xdist worker)."""
    if _state["cases"]:
        print(f"\nfuzz: {_state['cases']} cases, {_state['renders']} full renders")
        for line, n in sorted(_state["outcomes"].items(), key=lambda x: -x[1])[:25]:
            print(f"  {n:5d}  {line}")
        assert sum(_state["outcomes"].values()) >= _state["cases"], _state
        assert 0 < _state["renders"] <= _state["cases"] and "exit 0" in _state["outcomes"]
