"""How far the resolved protocol travels: the path of a run's settings through the package's modules.

    python bench/protocol_path.py [--pipeline astronaut|uav] [--out DIR]

Runs the pipeline on its embedded demo (one item) under a profiler hook and follows the settings: the first call
of each ``geoloc`` function outside ``geoloc.config`` that receives the resolved protocol or a settings object
(a section such as ``[match]``, or a copy made of one) as an argument is a step. Consecutive steps in one module are
one *stay*; a stay in a module that sits above the previous stay's module (in the layers of
docs/architecture.md, or in the same pipeline package when the module was visited before) is a *climb*: the
settings went back up instead of down. Prints one JSON document: the stays in order, their count, the modules
and climbs, and the loose values (arguments that are not the protocol or a section, but a field's value taken
out of one: a float ``threshold``) seen along the way.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

#: Layers of the package's top-level parts (docs/architecture.md), highest first.
LAYERS = {
    "": 6,
    "api": 6,
    "cli": 6,
    "astronaut": 5,
    "uav": 5,
    "alignment": 5,
    "aligners": 4,
    "localization": 4,
    "export": 4,
    "models": 4,
    "geometry": 3,
    "georef": 3,
    "imaging": 3,
    "config": 2,
    "run": 2,
}


def trace(run):
    """Steps ``(module, function, what it received)``: the first call of each geoloc function that receives the
    protocol or any settings object (a :class:`~geoloc.config.frozen.FrozenConfig`: a section, or a copy made of
    one), in call order, while ``start(protocol)`` runs ``run(protocol)``. The settings' own methods are not
    steps; a function called again (the next candidate) is not a new step."""
    from geoloc.config.frozen import FrozenConfig
    from geoloc.config.protocol import PipelineProtocol

    settings = (FrozenConfig, PipelineProtocol)
    steps: list[tuple[str, str, str]] = []
    seen: set = set()

    def hook(frame, event, arg):
        if event != "call" or frame.f_code in seen:
            return
        module = frame.f_globals.get("__name__", "")
        if not module.startswith("geoloc.") or module.startswith("geoloc.config"):
            return
        code = frame.f_code
        local = frame.f_locals
        names = [n for n in code.co_varnames[: code.co_argcount + code.co_kwonlyargcount] if n in local]
        if names and names[0] == "self" and isinstance(local["self"], settings):
            return
        got = [type(local[n]).__name__ for n in names if isinstance(local[n], settings)]
        if got:
            seen.add(code)
            steps.append((module, code.co_name, "+".join(dict.fromkeys(got))))

    def start(protocol):
        sys.setprofile(hook)
        try:
            run(protocol)
        finally:
            sys.setprofile(None)

    return steps, start


def _layer(module: str) -> int:
    part = module.split(".")[1] if "." in module else ""
    return LAYERS.get(part, 5)


def stays(steps) -> list[dict]:
    out: list[dict] = []
    for module, fn, got in steps:
        if out and out[-1]["module"] == module:
            out[-1]["functions"].append(fn)
            continue
        out.append({"module": module, "functions": [fn], "receives": got})
    seen: set[str] = set()
    for i, s in enumerate(out):
        prev = out[i - 1]["module"] if i else None
        s["climb"] = bool(prev) and (_layer(s["module"]) > _layer(prev) or s["module"] in seen)
        seen.add(s["module"])
    return out


def _summary(path: list[dict]) -> dict:
    return {
        "stays": len(path),
        "modules": len({s["module"] for s in path}),
        "climbs": sum(s["climb"] for s in path),
        "path": [
            f"{s['module']} ({', '.join(dict.fromkeys(s['functions']))}: {s['receives']}){' ↑' if s['climb'] else ''}"
            for s in path
        ],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pipeline", choices=("astronaut", "uav"), default="astronaut")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="geoloc-path-"))

    if args.pipeline == "astronaut":
        from geoloc.astronaut.pipeline import run_astronaut
        from geoloc.astronaut.protocol import load_protocol
        from geoloc.demo.astronaut import ensure_demo
        from geoloc.run.loop import RunOptions

        data = ensure_demo(out / "demo-data")
        protocol = load_protocol("earthmatch-aims")
        steps, start = trace(lambda p: run_astronaut(data, p, out_dir=out / "run", options=RunOptions(limit=1)))
    else:
        from geoloc.demo.uav import demo_config, ensure_demo
        from geoloc.run.loop import RunOptions
        from geoloc.uav.pipeline import run_uav
        from geoloc.uav.protocol import load_uav_protocol

        data = ensure_demo(demo_config())
        protocol = load_uav_protocol("uavloc-m3")
        steps, start = trace(lambda p: run_uav(data, out / "run", p, options=RunOptions(limit=1)))
    start(protocol)
    print(json.dumps({"pipeline": args.pipeline, **_summary(stays(steps))}, indent=2, ensure_ascii=False))


if __name__ == "__main__":
    main()
