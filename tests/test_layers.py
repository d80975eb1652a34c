"""The package's module graph, read from the source (every import, at module top or inside a function):
cli → pipelines → aligners/models → geometry/georef → base utilities → errors, nothing upward, no cycles."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import geoloc

ROOT = Path(geoloc.__file__).parent

#: Layer of each top-level part of the package, highest first; a module may import its own layer or lower ones.
LAYERS: dict[str, int] = {
    # the package root re-exports the public API, which runs the pipelines
    "": 6,
    "api": 6,
    "cli": 6,
    # pipelines and what runs them
    "astronaut": 5,
    "uav": 5,
    "demo": 5,
    "evaluation": 5,
    "training": 5,
    "levirgm": 5,
    "synthetic": 5,
    "alignment": 5,
    "report": 5,
    # aligners, models, and the localization core and exports built on them
    "aligners": 4,
    "models": 4,
    "localization": 4,
    "export": 4,
    # geometry and georeferencing
    "geometry": 3,
    "georef": 3,
    "imaging": 3,
    "plotting": 3,
    # base utilities; config: settings, presets and the protocol every preset shares (imports only errors)
    "config": 2,
    "tables": 2,
    "sampledata": 2,
    "weights": 2,
    "imagefile": 2,
    # the run infrastructure: loop, executors, logs, lock, atomic writes (imports only errors)
    "run": 2,
    "errors": 1,
}


def _modules() -> dict[str, Path]:
    mods = {}
    for path in ROOT.rglob("*.py"):
        parts = ["geoloc", *path.relative_to(ROOT).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


@functools.cache
def _graph() -> dict[str, set[str]]:
    """module → the geoloc modules it imports (``from pkg import sub`` counts as ``pkg.sub``)."""
    mods = _modules()

    def known(name: str) -> str:
        while name not in mods:
            name = name.rpartition(".")[0]
        return name

    graph = {}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        out = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                out |= {known(a.name) for a in node.names if a.name.split(".")[0] == "geoloc"}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                if base.split(".")[0] == "geoloc":
                    out |= {known(f"{base}.{a.name}") for a in node.names}
        graph[mod] = out - {mod}
    return graph


def _layer(mod: str) -> int:
    part = mod.split(".")[1] if "." in mod else ""
    assert part in LAYERS, f"{mod}: place geoloc.{part} in a layer of tests/test_layers.py"
    return LAYERS[part]


def test_every_module_has_a_layer():
    for mod in _graph():
        _layer(mod)


def test_no_import_points_upward():
    upward = sorted(
        f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
        for a, bs in _graph().items()
        for b in bs
        if _layer(b) > _layer(a)
    )
    assert not upward, "\n".join(upward)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def test_no_import_cycles():
    cycles = _cycles(_graph())
    assert not cycles, "\n".join(" ↔ ".join(c) for c in cycles)


def test_the_checks_see_a_cycle_and_an_upward_import():
    """The graph reader and the cycle finder on a known answer: they must catch what they guard against."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    graph = _graph()
    assert "geoloc.uav.frames" in graph["geoloc.uav.release"]  # from geoloc.uav.frames import ...
    assert "geoloc.uav.release" in graph["geoloc.uav.region"]  # from geoloc.uav import release
    assert (
        _layer("geoloc.cli.main")
        > _layer("geoloc.uav.pipeline")
        > _layer("geoloc.aligners.base")
        > _layer("geoloc.georef.raster")
        > _layer("geoloc.config.protocol")
        > _layer("geoloc.errors")
    )


#: The run machinery: it runs any pipeline's items and knows none of them.
INFRASTRUCTURE = {"run", "errors"}
#: What the machinery must not know: the aligners, models, geometry, and every pipeline.
DOMAIN = {
    "aligners",
    "models",
    "localization",
    "export",
    "geometry",
    "georef",
    "imaging",
    "plotting",
    "astronaut",
    "uav",
    "levirgm",
    "evaluation",
    "training",
    "synthetic",
    "demo",
    "report",
}
#: Pipelines, each a family of packages that may use each other but no other family (the demo generators, the
#: report and the CLI sit above them all and may use any).
PIPELINES = ({"astronaut"}, {"uav"}, {"levirgm", "evaluation", "training"})


def _part(mod: str) -> str:
    return mod.split(".")[1] if "." in mod else ""


def _infrastructure_to_domain(graph: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{a} imports {b}" for a, bs in graph.items() for b in bs if _part(a) in INFRASTRUCTURE and _part(b) in DOMAIN
    )


def _pipeline_to_pipeline(graph: dict[str, set[str]]) -> list[str]:
    family = {p: i for i, fam in enumerate(PIPELINES) for p in fam}
    return sorted(
        f"{a} imports {b}"
        for a, bs in graph.items()
        for b in bs
        if _part(a) in family and _part(b) in family and family[_part(a)] != family[_part(b)]
    )


def test_infrastructure_imports_no_domain():
    found = _infrastructure_to_domain(_graph())
    assert not found, "\n".join(found)


def test_config_imports_only_errors():
    """Settings, presets and protocols are read without building anything: geoloc.config knows only the errors."""
    found = sorted(
        f"{a} imports {b}"
        for a, bs in _graph().items()
        for b in bs
        if _part(a) == "config" and _part(b) not in {"config", "errors"}
    )
    assert not found, "\n".join(found)


def test_no_pipeline_imports_another():
    found = _pipeline_to_pipeline(_graph())
    assert not found, "\n".join(found)


def test_the_domain_checks_catch_what_they_guard_against():
    graph = {
        "geoloc.run.parallel": {"geoloc.localization.cascade"},
        "geoloc.uav.pipeline": {"geoloc.astronaut.dataset", "geoloc.localization.core"},
        "geoloc.training.trainer": {"geoloc.evaluation.metrics"},
        "geoloc.report.collect": {"geoloc.uav.pipeline"},
    }
    assert _infrastructure_to_domain(graph) == ["geoloc.run.parallel imports geoloc.localization.cascade"]
    assert _pipeline_to_pipeline(graph) == ["geoloc.uav.pipeline imports geoloc.astronaut.dataset"]
