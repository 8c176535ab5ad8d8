"""The import layering of docs/architecture.md: no module imports a module above it.

Every import of a dmpkit module is found by parsing the sources (module level and inside
functions alike, ``from . import x``, ``from .x import y``, ``import dmpkit.x``), so a lazy
import cannot hide an upward dependency or a circle.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "src" / "dmpkit"

# bottom to top; a module may import only modules of lower layers (see docs/architecture.md)
LAYERS = [
    ["errors", "_kernels", "_spd_kernel", "_rotation_kernel"],
    ["_checks", "_atomic", "modelformat", "regression", "plotting", "progress"],
    ["phase", "spaces", "trajectory"],
    ["basis", "io", "datasets"],
    ["dynamics"],
    ["couplings"],
    ["runner"],
    ["final_velocity", "ude"],
    ["fitting"],
    ["dmp"],
    ["rhythmic", "manifold"],
    ["sequence"],
    ["__init__"],
    ["scenes", "study"],
    ["cli", "study_cli"],
]
LAYER = {name: k for k, names in enumerate(LAYERS) for name in names}
TOP = len(LAYERS)  # subpackages (dmpkit.robot, ...) sit above the whole core


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE).with_suffix("").parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """The dmpkit modules the file ``path`` imports, as names relative to the package."""
    package = list(path.relative_to(PACKAGE).parts[:-1])  # where `from . import` looks
    return _imports_of(path.read_text(encoding="utf-8"), package)


def _imports_of(source: str, package: list[str]) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = [*base, *(node.module.split(".") if node.module else [])]
            elif node.module and (node.module == "dmpkit" or node.module.startswith("dmpkit.")):
                target = node.module.split(".")[1:]
            else:
                continue
            for alias in node.names:
                sub = [*target, alias.name]
                # `from . import x`: the module x if there is one, else a name of the package
                found.add(".".join(sub) if _exists(sub) else ".".join(target) or "__init__")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "dmpkit" or alias.name.startswith("dmpkit."):
                    found.add(".".join(alias.name.split(".")[1:]) or "__init__")
    return found


def _exists(parts) -> bool:
    if not parts:
        return False
    base = PACKAGE.joinpath(*parts)
    # a compiled module (setup.py) is a module too: its C source is beside the Python ones
    return (
        any(base.with_suffix(s).exists() for s in (".py", ".c")) or (base / "__init__.py").exists()
    )


def _layer(name: str) -> int:
    top = name.split(".")[0]
    if "." in name or (PACKAGE / top).is_dir():
        return TOP  # a subpackage module
    return LAYER[name]


CORE = sorted(p for p in PACKAGE.glob("*.py"))


def test_every_core_module_has_a_layer():
    names = {p.stem for p in CORE} | {p.stem for p in PACKAGE.glob("*.c")}
    assert names == set(LAYER), (
        "place new modules in LAYERS and docs/architecture.md: "
        f"{sorted(names - set(LAYER))} unplaced, {sorted(set(LAYER) - names)} gone"
    )


@pytest.mark.parametrize("path", CORE, ids=lambda p: p.stem)
def test_no_core_module_imports_upward(path):
    own = LAYER[path.stem]
    upward = {}
    for target in sorted(_imports(path)):
        if target.split(".")[0] == path.stem or target == path.stem:
            continue
        if _layer(target) >= own:
            upward[target] = _layer(target)
    assert not upward, f"{path.stem} (layer {own}) imports modules at or above it: {upward}"


# declared dependencies between subpackages (docs/architecture.md): the studio saves into the
# motion library (dmpkit.memory, standard library only)
SUBPACKAGE_USES = {("studio", "memory")}


def test_subpackages_only_import_the_core_or_themselves():
    for path in sorted(PACKAGE.glob("*/**/*.py")):
        sub = _module_name(path).split(".")[0]
        for target in _imports(path):
            first = target.split(".")[0]
            if (sub, first) in SUBPACKAGE_USES:
                continue
            assert first == sub or "." not in target and first in LAYER, (
                f"{_module_name(path)} imports {target}: a subpackage uses the core and itself only"
            )


def test_the_checker_sees_lazy_and_relative_imports():
    # the rule must catch what it is for: an import inside a function, `from . import x`
    src = (
        "from . import fitting, __version__\n"
        "from .errors import InvalidInputError\n"
        "def f():\n"
        "    from .manifold import ManifoldDMP\n"
        "    import dmpkit.io\n"
    )
    found = _imports_of(src, [])
    assert found == {"fitting", "__init__", "errors", "manifold", "io"}
    assert _layer("manifold") > LAYER["dmp"] and _layer("__init__") > LAYER["dmp"]
    assert _imports_of("from ..dmp import DMP\nfrom . import _no_such\n", ["robot"]) == {
        "dmp",
        "robot",
    }
    assert _layer("robot.scenes") == TOP
