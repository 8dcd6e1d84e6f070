"""Every ```python block in README.md and docs/*.md runs as written, from the repo root."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]


def python_blocks():
    for path in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        text = path.read_text(encoding="utf-8")
        for m in re.finditer(r"^```python\n(.*?)^```", text, re.S | re.M):
            line = text[: m.start()].count("\n") + 1
            yield pytest.param(m.group(1), id=f"{path.relative_to(REPO)}:{line}")


BLOCKS = list(python_blocks())


def test_the_docs_have_python_blocks():
    names = {p.id.split(":")[0] for p in BLOCKS}
    assert "README.md" in names and "docs/README-fitting.md" in names


@pytest.mark.parametrize("code", BLOCKS)
def test_python_block_uses_only_names_it_defines(code, tmp_path):
    """Undefined names (a missing `import jax`) and syntax errors, found without
    running the block (ruff's pyflakes rules)."""
    path = tmp_path / "block.py"
    path.write_text(code)
    ruff = pathlib.Path(sys.executable).with_name("ruff")
    r = subprocess.run(
        [str(ruff), "check", "--no-cache", "--isolated", "--select", "F821", str(path)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr


# Running them compiles a render and its gradient (README, 205 s) or two fits
# (docs/README-fitting.md, 285 s) on 2 cores under a load average of 16,
# 2026-12-17: `make test-all` runs them, `make test` does not.
@pytest.mark.expensive
@pytest.mark.parametrize("code", BLOCKS)
def test_python_block_runs_as_written(code, tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu", SPECTRALGRAD_XLA_CACHE="off")
    r = subprocess.run(
        [sys.executable, "-c", code],
        cwd=REPO,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
