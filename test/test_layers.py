"""The import pyramid: a module imports only modules of its own layer or below.

The data flow is the architecture (keypoint message -> adapter -> arrays -> optimiser -> result ->
message builders -> publishers), so the layers are: basic helpers, body models, the optimiser and
the message adapters, the ROS pipeline and node, then the tools built on them (bags, benchmarks,
command-line tools). A lower layer that imports a higher one (the optimiser reaching into the
benchmark, say) makes the pieces impossible to use alone; this test names every such import.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Module prefix -> layer; the longest matching prefix decides. A new sub-package gets a row here.
LAYERS: dict[str, int] = {
    "mfpm_ros": 0,                   # the package root (DATA_DIR)
    "mfpm_ros.files": 0,
    "mfpm_ros.geometry": 0,
    "mfpm_ros.model": 1,
    "msg_adapters": 2,
    "mfpm_ros.fitting": 2,
    "mfpm_ros.lifter": 2,            # the lifter the fitter starts from (inference only)
    "mfpm_ros.mocap": 2,             # BVH, retargeting, the prior builder: model only
    "mfpm_ros.ros": 3,
    "mfpm_ros.bags": 4,
    "mfpm_ros.bench": 4,
    "mfpm_ros.lifter.training": 4,   # its training data uses the benchmark's detector model
    "mfpm_ros.tools": 5,
    "mfpm_ros.testing": 5,           # runs the node and the bag tools, scores with bags.evaluate
}
OURS = ("mfpm_ros", "msg_adapters")


def layer_of(module: str) -> int:
    best = max((prefix for prefix in LAYERS if module == prefix or module.startswith(prefix + ".")),
               key=len, default=None)
    assert best is not None, f"{module} has no layer: add its sub-package to LAYERS"
    return LAYERS[best]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported module) for every import of our packages in the file, relative ones
    resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            # `from pkg import sub` may name a sub-module: count the deeper name where it is one
            for alias in node.names:
                deeper = f"{base}.{alias.name}"
                candidate = ROOT / Path(*deeper.split("."))
                is_module = candidate.with_suffix(".py").is_file() or candidate.is_dir()
                found.append((node.lineno, deeper if is_module else base))
    return [(line, name) for line, name in found if name.split(".")[0] in OURS]


def test_no_module_imports_a_higher_layer():
    sources = sorted(p for package in OURS for p in (ROOT / package).rglob("*.py"))
    assert len(sources) > 40
    upward = []
    for path in sources:
        module = module_name(path)
        own = layer_of(module)
        for line, imported in imports_of(path, module):
            if layer_of(imported) > own:
                upward.append(f"{path.relative_to(ROOT)}:{line} ({module}, layer {own}) imports "
                              f"{imported} (layer {layer_of(imported)})")
    assert not upward, "imports that climb the pyramid:\n" + "\n".join(upward)


def test_the_check_sees_an_upward_import(tmp_path):
    """The checker itself: a fitting module importing the benchmark is caught."""
    probe = ROOT / "mfpm_ros" / "fitting" / "energy.py"
    fake = tmp_path / "probe.py"
    fake.write_text("from mfpm_ros.bench import metrics\nfrom . import priors\n")
    found = imports_of(fake, "mfpm_ros.fitting.probe")
    assert (1, "mfpm_ros.bench.metrics") in found and (2, "mfpm_ros.fitting.priors") in found
    assert layer_of("mfpm_ros.bench.metrics") > layer_of(module_name(probe))
