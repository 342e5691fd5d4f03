"""The package's stages import downward only: spec -> model/template -> layout/estimator/fabrication -> runtime ->
flight -> simulation -> mission -> design studies and the CLI; the onboard runtime never loads the optics; one
permittivity profile."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "wi2sar"

# The stages, lowest first. A module may import its own stage and any lower one, nothing higher.
RANK = {"errors": 0, "tomlfile": 0, "frames": 0, "resources": 0, "cpu": 0, "cache": 0, "spec": 0,
        "optics": 1, "template": 1,
        "array": 2, "doa": 2, "fabrication": 2,
        "runtime": 3,
        "flight": 4,
        "sim": 5,
        "mission": 6,
        "design": 7, "cli": 7, "__main__": 7}


def _stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "wi2sar" else None


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every wi2sar import in a file, at any depth (a lazy import inside a function counts)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
    return [(n, m) for n, m in out if _stage(m)]


def test_every_stage_has_a_rank():
    stages = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    stages |= {p.stem for p in PKG.glob("*.py") if p.stem != "__init__"}
    assert stages - set(RANK) == set(), "a new stage needs its place in RANK"


def test_no_stage_imports_a_higher_one():
    bad = []
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG)
        own = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        if own not in RANK:
            continue
        for line, mod in _imports(f):
            st = _stage(mod)
            if st in RANK and RANK[st] > RANK[own]:
                bad.append(f"wi2sar/{rel}:{line} ({own}) imports {mod} ({st})")
    assert bad == []


@pytest.mark.parametrize("modules", [
    ["wi2sar.runtime." + p.stem for p in sorted((PKG / "runtime").glob("*.py")) if p.stem != "__init__"],
    ["wi2sar.mission.live", "wi2sar.mission.fly", "wi2sar.mission.estimation", "wi2sar.doa.finder"],
])
def test_the_onboard_path_never_loads_the_optics(modules):
    """What flies (the runtime, the live mission, the estimator) imports without the ray-optics model."""
    code = ("import sys\n" + "".join(f"import {m}\n" for m in modules)
            + "print(sorted(m for m in sys.modules if m.startswith('wi2sar.optics')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_one_permittivity_profile():
    """eps(r) is written once: the spec's lens and the optics model both evaluate wi2sar.spec.profile."""
    import numpy as np

    from wi2sar.optics.params import eps_real, params_from_spec
    from wi2sar.spec.lens import load_lens
    from wi2sar.spec.profile import luneburg_eps

    hits = [f.relative_to(PKG) for f in PKG.rglob("*.py") if "1.0 - (r" in f.read_text() or "(1.0 - rq)" in
            f.read_text()]
    assert [str(h) for h in hits] == ["spec/profile.py"]
    spec = load_lens(PKG.parent / "lenses" / "wifi-5g-15cm.toml")
    x = np.linspace(0.0, 1.0, 11)
    ideal = luneburg_eps(x, 1.0, 1.0)
    np.testing.assert_allclose(np.asarray(ideal), 2.0 - x**2, atol=1e-12)  # Luneburg's closed form
    np.testing.assert_allclose(np.asarray(spec.eps_at(x)), np.asarray(eps_real(params_from_spec(spec, "spec"), x)),
                               atol=1e-12)
