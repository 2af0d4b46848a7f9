"""The package layering (docs/architecture.md): every import in fdm_jax/ points down the pipeline, no two
files import each other in a circle, and planning runs without the training package."""

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fdm_jax"

# Bottom to top: a layer may import itself and the layers of lower rank. train and eval share a rank and
# import neither each other; the pipeline (the reproduce stages) composes both below the command line. "core" is the top-level modules (io, blocks,
# geometry, perf, stats, paper, keys, provenance); "cli" is fdm_jax/__main__.py and cli_parse.py.
RANK = {"core": 0, "terrain": 1, "robots": 2, "sim": 3, "data": 4, "models": 5, "locomotion": 5, "plan": 6, "train": 7, "eval": 7,
        "pipeline": 8, "cli": 9}


def layer_of(module: str) -> str:
    parts = module.split(".")
    if parts[1:] in (["__main__"], ["cli_parse"]):
        return "cli"
    if len(parts) > 1 and (PACKAGE / parts[1]).is_dir():
        return parts[1]
    return "core"


def module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_modules(tree: ast.AST) -> set[str]:
    """fdm_jax modules imported anywhere in a file (function-level imports included). `from pkg import x`
    names the submodule pkg.x where one exists, else pkg."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("fdm_jax")}
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("fdm_jax"):
            base = PACKAGE.parent.joinpath(*node.module.split("."))
            for alias in node.names:
                sub = base / alias.name
                found.add(f"{node.module}.{alias.name}" if sub.is_dir() or sub.with_suffix(".py").exists()
                          else node.module)
    return found


def import_graph(files=None) -> dict[str, set[str]]:
    files = files if files is not None else sorted(PACKAGE.rglob("*.py"))
    return {module_name(f): imported_modules(ast.parse(f.read_text(), str(f))) for f in files}


def layering_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, imports in sorted(graph.items()):
        own = layer_of(module)
        for target in sorted(imports):
            other = layer_of(target)
            if RANK[other] > RANK[own] or (RANK[other] == RANK[own] and other != own):
                bad.append(f"{module} ({own}) imports {target} ({other})")
    return bad


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles between files, found by depth-first search; a package's __init__ re-exporting its own
    submodules is not one (the submodules never import their package's __init__)."""
    cycles, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if nxt == node:
                continue
            if state.get(nxt) == "open":
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return cycles


def test_every_import_points_down_the_layers():
    assert layering_violations(import_graph()) == []


def test_no_import_circle_between_files():
    assert import_cycles(import_graph()) == []


def test_the_check_catches_back_arrows_and_circles():
    """Earlier back-arrows (plan -> train, robots -> sim, sim -> data, data -> plan, plan -> eval, and
    train -> eval across the top rank) and a circle."""
    graph = {
        "fdm_jax.plan.navigate": {"fdm_jax.train.checkpoint"},
        "fdm_jax.robots.trot": {"fdm_jax.sim.env"},
        "fdm_jax.sim.rollout": {"fdm_jax.data.commands"},
        "fdm_jax.data.collect": {"fdm_jax.plan.api"},
        "fdm_jax.plan.bench": {"fdm_jax.train.bench"},
        "fdm_jax.plan.episodes": {"fdm_jax.eval.metrics"},
        "fdm_jax.train.trainer": {"fdm_jax.eval.metrics"},
        "fdm_jax.geometry": set(),
    }
    assert len(layering_violations(graph)) == 7
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert layering_violations({"fdm_jax.train.cli": {"fdm_jax.plan.driven", "fdm_jax.geometry"}}) == []


def test_each_package_says_what_it_may_import():
    for init in sorted(PACKAGE.glob("*/__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert "May import" in doc, f"{init} has no 'May import' line in its docstring"


BLOCK_TRAIN = """
import sys
class _BlockTrain:
    def find_spec(self, name, path=None, target=None):
        if name == "fdm_jax.train" or name.startswith("fdm_jax.train."):
            raise ImportError(f"{name} is blocked: planning must not need the training package")
sys.meta_path.insert(0, _BlockTrain())
"""


def run_without_train(code: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_TRAIN + code], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """A one-epoch FDM run on synthetic windows (the training package is allowed here)."""
    import numpy as np

    from fdm_jax.train.losses import FDMLossConfig
    from fdm_jax.train.synthetic import SMALL_FDM_CONFIG, half_command_windows
    from fdm_jax.train.trainer import TrainConfig, fit

    out = tmp_path_factory.mktemp("layers") / "run"
    data = half_command_windows(32, seed=0)
    cfg = TrainConfig(epochs=1, batch_size=16, progress=False)
    fit("fdm", SMALL_FDM_CONFIG, FDMLossConfig(), cfg, data, np.arange(24), data, np.arange(24, 32), out)
    return out


def test_load_model_make_planner_and_navigate_run_without_the_training_package(trained_run, tmp_path):
    blocked = run_without_train("import fdm_jax.train.synthetic")
    assert blocked.returncode != 0 and "is blocked" in blocked.stderr  # the block itself works

    code = f"""
import numpy as np, jax
import fdm_jax
from fdm_jax.plan import MPPIConfig
model = fdm_jax.load_model({str(trained_run)!r})
planner = fdm_jax.make_planner(model, MPPIConfig(population=16, iterations=1))
obs = {{name: np.zeros(shape, np.float32) for name, shape in model.input_shapes.items()}}
state, command, info = planner(planner.init(), obs, np.array([2.0, 0.0]), jax.random.key(1))
assert command.shape == (3,) and np.all(np.isfinite(command))
from fdm_jax.__main__ import main
main(["navigate", "--world", "nav2d", "--planner", "heuristic", "--episodes", "1", "--batch-envs", "1",
      "--plot-episodes", "0", "--backend", "mujoco", "--no-progress", "--out", {str(tmp_path / "nav")!r}])
assert not any(name.startswith("fdm_jax.train") for name in sys.modules)
print("OK")
"""
    result = run_without_train(code)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().endswith("OK")
