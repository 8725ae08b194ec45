"""The layers of the toolkit import only the layers before them (the developers' guide):
YAML/Jinja -> spec models -> compiled objects -> pipelines -> the CLI. Peers in one layer do not
import each other, so `durable` and `native` style splits stay free of import circles."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "toolkit"
LAYERS = [{"files", "shipped"},           # helpers with no toolkit imports
          {"spec"},                        # pydantic models of the declared files
          {"rules"},                       # the compiled rule engines and the static analysis
          {"prompts", "rewards"},          # compiled renderer / reward, over the engine
          {"sim"},                         # BlueSky episodes flown by a policy
          {"dataset", "train", "evaluate"},  # the pipelines
          {"cli"}]                         # the thin command line
LAYER_OF = {name: i for i, names in enumerate(LAYERS) for name in names}


def imports(path: Path) -> set[str]:
    """The toolkit packages a module imports (at the top or inside functions)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 else []
        out |= {n.split(".")[1] for n in names if n.startswith("toolkit.")}
    return out


def test_every_package_has_a_layer():
    packages = {p.name if p.is_dir() else p.stem for p in PACKAGE.iterdir()
                if (p.is_dir() and (p / "__init__.py").is_file()) or (p.suffix == ".py" and p.stem != "__init__")}
    assert packages == set(LAYER_OF)


def test_each_layer_imports_only_the_layers_before_it():
    wrong = []
    for path in sorted(PACKAGE.rglob("*.py")):
        own = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if own == "__init__":
            continue
        for target in imports(path) - {own}:
            if LAYER_OF[target] >= LAYER_OF[own]:
                wrong.append(f"{path.relative_to(PACKAGE.parent)} imports toolkit.{target}")
    assert wrong == []
