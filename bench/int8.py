"""loretta with its ONNX Runtime backbone in int8: ``bench/speed.py``'s timing and scoring with quantized graphs.

    .venv/bin/python bench/int8.py --calibration CAL [bench/speed.py's options]

Each backbone graph the aligner exports (one per image size) is quantized statically before ONNX Runtime loads it:
QDQ format, int8 weights per output channel, uint8 activations, ranges from the min and max over the first 32
PNGs of ``CAL`` (a LEVIR-GM folder that does not hold the scored pairs, e.g. ``geoloc levirgm make --out CAL
--n-train 0 --n-val 16 --n-test 0 --seed 7``), each resized to that size and reduced to its channel mean, as the
backbone sees it. The quantized graphs live in a temporary folder for the run. Every loretta variant whose
backbone runs on ONNX Runtime (``--variant int8=loretta:runtime=onnx``; ``auto`` takes OpenVINO where it is
installed) is int8; OpenVINO, torch and sift are unchanged, and ``bench/speed.py`` with the same options gives
float32. Gains need int8 dot-product instructions (AVX-512 VNNI or AVX-VNNI on x86).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

CALIBRATION_IMAGES = 32


def calibration_inputs(folder: Path, hw: tuple[int, int]) -> list[dict]:
    """The backbone's inputs from ``folder``'s first PNGs at size ``hw``, resized as the aligner resizes its images:
    (1, 1, H, W) float32 channel means in [0, 1]."""
    from geoloc.aligners.loretta import _to_tensor
    from geoloc.models.loretta.backbones import channel_mean

    files = sorted(folder.rglob("*.png"))[:CALIBRATION_IMAGES]
    if not files:
        raise SystemExit(f"no PNG images under {folder}")
    return [
        {"image": channel_mean(_to_tensor(np.asarray(Image.open(f).convert("RGB")), (hw[1], hw[0]))).numpy()}
        for f in files
    ]


def quantize_exports(calibration: Path, out: Path) -> None:
    """Make every OrtBackbone of this process open an int8 copy of its float32 export (kept under ``out``)."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from geoloc.models.loretta.onnx_runtime import OrtBackbone

    float_graph = OrtBackbone._graph

    class Reader(CalibrationDataReader):
        def __init__(self, inputs: list[dict]):
            self.inputs = iter(inputs)

        def get_next(self):
            return next(self.inputs, None)

    def int8_graph(self, hw: tuple[int, int]) -> str:
        source = float_graph(self, hw)
        if not isinstance(source, str):
            raise SystemExit("the float32 export could not be cached: set GEOLOC_CACHE to a writable folder")
        target = out / Path(source).name.replace(".onnx", "-int8.onnx")
        if not target.is_file():
            prepared = out / Path(source).name
            quant_pre_process(source, str(prepared), skip_symbolic_shape=True)
            quantize_static(
                str(prepared),
                str(target),
                Reader(calibration_inputs(calibration, hw)),
                quant_format=QuantFormat.QDQ,
                per_channel=True,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
            )
        return str(target)

    OrtBackbone._graph = int8_graph


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], add_help=False)
    ap.add_argument("--calibration", type=Path, required=True, help="a LEVIR-GM folder of calibration images")
    args, rest = ap.parse_known_args(argv)
    import speed  # this folder's bench/speed.py

    with tempfile.TemporaryDirectory() as tmp:
        quantize_exports(args.calibration, Path(tmp))
        return speed.main(rest)


if __name__ == "__main__":
    sys.exit(main())
