"""The library's layers run one way (models -> features -> estimation -> controllers ->
systems -> simulators -> checks, figures -> configs, experiments -> command line).

The imports of every module of `vslib` are read with `ast` (nothing is imported): each
import of another vslib module must point down the order below, no vslib import may sit
inside a function, and no module may use another module's underscore names.
"""

import ast
import json
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "vslib"

#: Bottom to top. A module may import only modules that come before it.
ORDER = [
    "errors",
    "linalg",
    "ode",
    "processes",
    "gains",
    "protocols",
    "urdf",
    "robots",
    "kernels",
    "camera",
    "imagelines",
    "points",
    "lines",
    "estimation",
    "control",
    "excitation",
    "systems",
    "lyapunov",
    "simulate",
    "batched",
    "vision",
    "plant_pybullet.sensing",
    "plant_pybullet.scene",
    "plant_pybullet.plant",
    "plant_pybullet",
    "checks",
    "identification",
    "figures",
    "diagrams",
    "animations",
    "config",
    "experiments",
    "multirate",
    "baselines",
    "outputs",
    "sweeps",
    "runner",
    "cli",
    "__main__",
    "",  # the package itself: vslib/__init__.py, the curated top level
]
RANK = {name: i for i, name in enumerate(ORDER)}

#: Third-party modules that may be imported inside a function: optional extras and
#: python-control, whose import costs about 1.2 s.
LAZY_ALLOWED = {
    "pybullet",
    "skimage",
    "control",
    "papermill",
    "nbformat",
    "nbclient",
    "ipykernel",
    "jupyter_client",
    "traitlets",
    "nbconvert",
    "playwright",
    "dask",
    "distributed",
    "IPython",
    "numba",
    "pyarrow",
    "tqdm",
    "psutil",
}


def module_name(path):
    relative = path.relative_to(PACKAGE).with_suffix("")
    parts = list(relative.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules():
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


ALL = modules()


def vslib_imports(name, path):
    """``(target, lineno, inside_function, imported_names)`` for each vslib import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    functions = [
        n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
    ]
    nested = {id(n) for f in functions for n in ast.walk(f) if n is not f}
    out = []
    for node in ast.walk(tree):
        inside = id(node) in nested
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                target = ".".join([*base, *([node.module] if node.module else [])])
            elif node.module == "vslib":
                target = ""
            elif node.module and node.module.startswith("vslib."):
                target = node.module[len("vslib.") :]
            else:
                out.append((None, node.module, node.lineno, inside, []))
                continue
            names = [alias.name for alias in node.names]
            submodules = [n for n in names if ".".join(filter(None, [target, n])) in ALL]
            if submodules:  # from . import runner, from vslib import runner
                for alias in submodules:
                    out.append(
                        (".".join(filter(None, [target, alias])), None, node.lineno, inside, [])
                    )
                names = [n for n in names if n not in submodules]
                if not names:
                    continue
            if node.module is None:  # from . import x
                for alias in names:
                    out.append((f"{target}.{alias}".strip("."), None, node.lineno, inside, []))
            else:
                out.append((target, None, node.lineno, inside, names))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "vslib" or alias.name.startswith("vslib."):
                    out.append((alias.name[len("vslib.") :], None, node.lineno, inside, []))
                else:
                    out.append((None, alias.name, node.lineno, inside, []))
    return out


def resolve(target, known):
    """The known module a dotted import target refers to (a package or its module)."""
    while target not in known and "." in target:
        target = target.rpartition(".")[0]
    return target


def test_every_module_has_a_layer():
    missing = sorted(set(ALL) - set(RANK))
    assert not missing, f"place these modules in ORDER of tests/test_layers.py: {missing}"


@pytest.mark.parametrize("name", sorted(ALL), ids=lambda n: n or "vslib")
def test_imports_point_down(name):
    problems = []
    for target, third_party, line, inside, imported in vslib_imports(name, ALL[name]):
        where = f"vslib/{ALL[name].relative_to(PACKAGE)}:{line}"
        if target is None:
            root = (third_party or "").split(".")[0]
            if inside and root not in LAZY_ALLOWED:
                problems.append(f"{where}: function-level import of {third_party}")
            continue
        module = resolve(target, ALL)
        if inside:
            problems.append(f"{where}: function-level import of vslib.{module}")
        if module == name or module.startswith(name + ".") and ALL[name].name == "__init__.py":
            continue  # a package re-exporting its own modules
        if RANK.get(module, -1) >= RANK[name]:
            problems.append(f"{where}: vslib.{name or '__init__'} imports vslib.{module} (up)")
        private = [n for n in imported if n.startswith("_") and module != name.rpartition(".")[0]]
        if private:
            problems.append(f"{where}: imports private names {private} of vslib.{module}")
    assert not problems, "\n".join(problems)


#: Documented public names of the standard library that begin with an underscore.
PUBLIC_UNDERSCORE_NAMES = {"os._exit"}


def test_no_module_uses_another_modules_private_attributes():
    """``obj._name`` is fine on ``self``/``cls`` or for a name the same module defines
    (its own classes' members); otherwise it is another module's secret."""
    problems = []
    for _name, path in ALL.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        own = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name):
                if node.value.id in {"self", "cls"}:
                    own.add(node.attr)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                own.add(node.target.id)
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
                and node.attr not in own
                and (ast.unparse(node) not in PUBLIC_UNDERSCORE_NAMES)
            ):
                problems.append(f"vslib/{path.relative_to(PACKAGE)}:{node.lineno}: .{node.attr}")
    assert not problems, "\n".join(problems)


NOTEBOOKS = sorted((PACKAGE.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_name_no_private_member(path):
    """A notebook calls the library's public names only (`obj._x`, `module._x`)."""
    problems = []
    for cell in json.loads(path.read_text(encoding="utf-8"))["cells"]:
        if cell["cell_type"] != "code":
            continue
        tree = ast.parse("".join(cell["source"]))
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
                if not node.attr.startswith("__"):
                    problems.append(f"cell {cell.get('id')}: .{node.attr}")
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("vslib"):
                problems += [
                    f"cell {cell.get('id')}: imports {alias.name} from {node.module}"
                    for alias in node.names
                    if alias.name.startswith("_")
                ]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_code_cells_stay_short(path):
    """Notebooks call the library; a code cell over 40 lines holds logic that belongs there."""
    cells = json.loads(path.read_text(encoding="utf-8"))["cells"]
    long = [
        (cell.get("id"), len("".join(cell["source"]).splitlines()))
        for cell in cells
        if cell["cell_type"] == "code" and len("".join(cell["source"]).splitlines()) > 40
    ]
    assert not long, f"code cells longer than 40 lines: {long}"


def test_the_package_docstring_lists_every_module():
    """``help(vslib)`` names every module of the order above, so a reader finds them."""
    import vslib

    listed = set(re.findall(r"``([a-z_]+)``", vslib.__doc__.split("Modules, bottom to top", 1)[1]))
    modules = {name for name in ORDER if name and name != "__main__" and "." not in name}
    assert modules - listed == set(), f"not in vslib's docstring: {sorted(modules - listed)}"
