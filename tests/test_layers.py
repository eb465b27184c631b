"""The package's layers import downwards only, at the top of a module or inside a function:
no module imports from a layer above its own, and train/'s modules have no import cycle
(config -> stages -> loop, with runs and batches below them)."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "controlmat"

#: Each layer may import from the layers before it, never from those after.
LAYERS = ["errors", "choices", "progress", "material", "render", "baselines", "data", "models", "diffusion",
          "pipeline", "outputs", "eval", "train", "app", "demo", "cli"]


def _imports(path: Path) -> list[str]:
    """The controlmat modules a file imports from (``from controlmat.train import state`` as
    ``controlmat.train.state``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("controlmat"):
            if node.module in ("controlmat", "controlmat.train"):
                out += [f"{node.module}.{a.name}" for a in node.names]
            else:
                out.append(node.module)
    return out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    found = []
    for start in graph:
        stack = [(start, [start])]
        while stack:
            node, path = stack.pop()
            for d in graph.get(node, ()):
                if d == start:
                    found.append(path + [d])
                elif d not in path:
                    stack.append((d, path + [d]))
    return found


def test_lower_layers_never_import_higher_ones():
    upward = []
    for f in SRC.rglob("*.py"):
        me = f.relative_to(SRC).with_suffix("").parts[0]
        if me not in LAYERS:
            continue
        for module in _imports(f):
            dep = module.split(".")[1]
            if dep in LAYERS and LAYERS.index(dep) > LAYERS.index(me):
                upward.append(f"{f.relative_to(SRC)} imports {module}")
    assert not upward, upward
    assert {p.relative_to(SRC).with_suffix("").parts[0] for p in SRC.glob("*") if p.suffix == ".py" or
            (p.is_dir() and (p / "__init__.py").exists())} - {"__init__"} <= set(LAYERS)  # every layer placed


def test_train_modules_have_no_import_cycle():
    graph = {f.stem: {m.split(".")[2] for m in _imports(f) if m.startswith("controlmat.train.")} - {f.stem}
             for f in (SRC / "train").glob("*.py")}
    assert graph["runs"] and "loop" not in graph["runs"] and "stages" not in graph["runs"]
    assert not _cycles(graph), _cycles(graph)[:3]
