"""Every repository path the README and docs/ write exists: backticked paths (``vnqp/...``,
``experiments/...``, ``docs/...``, ``tests/...``, ``conf/...``, ``.ci/...``) and relative
Markdown links. Placeholders (``<gait>``, ``*``, ``bench_*.py``) and what the apps write at
run time (``outputs/``, ``multirun/``, ``runs/``) are not repository paths. And the README's
Python snippets print what they claim (the QP's in the default run; the two that compile a
whole controller or a BoxDDP solve are ``slow``)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
        *sorted((ROOT / "vnqp").rglob("README.md"))]
TICKED = re.compile(r"`((?:vnqp|experiments|docs|tests|conf|\.ci)/[^`\s]*)`")
LINK = re.compile(r"\]\(([^)\s]+)\)")
PLACEHOLDER = re.compile(r"[<>*{}$…]|\.\.\.")


def _ticked(text: str) -> list[str]:
    """Backticked repository paths, without ``::test`` / ``:line`` suffixes and trailing
    punctuation; placeholders dropped."""
    out = []
    for p in TICKED.findall(text):
        p = re.split(r"::|:\d", p)[0].rstrip(".,;:)")
        if not PLACEHOLDER.search(p):
            out.append(p)
    return out


def _linked(doc: Path, text: str) -> list[Path]:
    """Relative link targets of ``doc`` inside the repository (anchors dropped)."""
    out = []
    for target in LINK.findall(text):
        target = target.split("#")[0]
        if not target or re.match(r"[a-z]+:", target):
            continue
        path = (doc.parent / target).resolve()
        if ROOT in path.parents or path == ROOT:
            out.append(path)
    return out


@pytest.mark.parametrize("doc", DOCS, ids=lambda d: str(d.relative_to(ROOT)))
def test_every_path_a_doc_writes_exists(doc):
    text = doc.read_text()
    missing = [p for p in _ticked(text) if not (ROOT / p).exists()]
    missing += [str(p.relative_to(ROOT)) for p in _linked(doc, text) if not p.exists()]
    assert not missing, f"{doc.relative_to(ROOT)} names paths that do not exist: {missing}"


def test_the_path_check_sees_paths():
    """The patterns find what they are for (so that the test above can fail)."""
    text = ("see `vnqp/apps/cli.py`, `conf/gait/trot.yaml`, `tests/test_cli.py::test_x`, "
            "`vnqp/assets/valuenet/<gait>`, `experiments/bench_*.py` and "
            "[results](docs/results.md#how-much-data), [web](https://example.org)")
    assert _ticked(text) == ["vnqp/apps/cli.py", "conf/gait/trot.yaml", "tests/test_cli.py"]
    assert _linked(ROOT / "README.md", text) == [ROOT / "docs" / "results.md"]
    assert not (ROOT / "conf").exists()  # the configs moved into the package (issue 36)


def _snippets() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)


def _run_snippet(i: int, tmp_path) -> str:
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", _snippets()[i]], cwd=tmp_path,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "warp" not in res.stdout + res.stderr
    return res.stdout


def test_the_readme_has_its_three_snippets():
    s = _snippets()
    assert len(s) == 3 and "Controller.load" in s[0] and "ForceQPSolver" in s[1]
    assert "problem_from_config" in s[2] and "valuenet_source" in s[2]


def test_the_qp_snippet_prints_forces_that_carry_the_robot(tmp_path):
    """README's force-QP snippet: the two stance feet's vertical forces carry about the
    robot's weight (H = 1e4: 98 % of m g by the closed form its comment gives), nothing on
    the swing feet, status 0."""
    out = _run_snippet(1, tmp_path)
    total = float(re.search(r"sum Fz ([\d.]+) N carries m g = 24\.5 N", out).group(1))
    h, r, dt, m, g = 1e4, 1e-3, 0.004, 2.5, 9.81  # v' = F dt / m - g dt; r |F|^2 over 2 feet
    expected = h * dt / m * g * dt / (h * (dt / m) ** 2 + r / 2)
    assert abs(total - expected) < 0.1 and 0.95 * m * g < total < m * g
    assert "status 0" in out


@pytest.mark.slow  # ~25 s: the public controller's first compile and 2 s of MuJoCo C
def test_the_controller_snippet_prints_the_velocity_it_achieves(tmp_path):
    out = _run_snippet(0, tmp_path)
    got = re.search(r"command \(0\.3, 0\.0\) m/s, achieved \[([-\d. ]+)\] m/s", out).group(1)
    vx, vy = map(float, got.split())
    assert abs(vx - 0.3) < 0.03 and abs(vy) < 0.05


@pytest.mark.slow  # ~30 s: a BoxDDP solve of 250 knots and a 4-robot closed loop compile
def test_the_stages_snippet_prints_the_solve_and_the_nets_loop(tmp_path):
    out = _run_snippet(2, tmp_path)
    assert re.search(r"BoxDDP: \d+ iterations, converged True", out)
    rows = re.findall(r"ValueNet, centroidal model, command \[.*\] m/s: velocity RMSE "
                      r"([\d.]+) m/s, fell False", out)
    assert len(rows) == 4 and all(float(e) < 0.1 for e in rows)
