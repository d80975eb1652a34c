"""Four OpenVINO backbones of XFeat (seeded random weights) compiled, then run for the first time at once on four
threads of this fresh process; prints how many threads are still running after a minute (0: none hung).

    python tests/models/loretta/openvino_first_inference.py
"""

import tempfile
import threading

import torch

from geoloc.models.loretta.backbones import XFeatBackbone
from geoloc.models.loretta.openvino_runtime import OvBackbone


def main() -> None:
    torch.manual_seed(0)
    net = XFeatBackbone(allow_random=True).eval()
    with tempfile.TemporaryDirectory() as cache:
        backbones = [OvBackbone(net, threads=1, cache_dir=cache) for _ in range(4)]
        for b in backbones:
            b.session((64, 64))  # compiled; none has run yet
        start = threading.Barrier(len(backbones))

        def first_inference(b: OvBackbone) -> None:
            start.wait()
            with torch.inference_mode():
                b(torch.rand(1, 3, 64, 64))

        threads = [threading.Thread(target=first_inference, args=(b,), daemon=True) for b in backbones]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        print(sum(t.is_alive() for t in threads))


if __name__ == "__main__":
    main()
