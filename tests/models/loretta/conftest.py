import pytest
import torch


@pytest.fixture
def random_xfeat():
    """XFeat's backbone with seeded random weights (no wheel needed), frozen: for the exported runtimes' tests."""
    pytest.importorskip("kornia")
    from geoloc.models.loretta.backbones import XFeatBackbone

    torch.manual_seed(0)
    return XFeatBackbone(allow_random=True).eval()


@pytest.fixture
def align_s2_pair(s2_pair, tmp_path, monkeypatch):
    """``align(variants)`` → ({name: Correspondences}, {name: the affine prior at the query's corners (4, 2)}): the
    shipped default model with each variant's options on the real Sentinel-2 pair (query turned 10°, scaled 0.8),
    at 256² with an empty cache of exports in ``tmp_path``."""
    import cv2
    import numpy as np

    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.aligners.registry import available
    from geoloc.geometry.verify import image_corners, project_points
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image

    if not available("loretta"):
        pytest.skip(available("loretta").reason)
    monkeypatch.setenv("GEOLOC_CACHE", str(tmp_path))
    query = cv2.imread(str(s2_pair["query"]), cv2.IMREAD_GRAYSCALE)
    ref = prepare_image(GeoRaster.open(s2_pair["reference"])).image
    opts = {"input_size": 256, "num_samples": 500, "threads": 1}

    def align(variants: dict) -> tuple[dict, dict]:
        res = {name: LorettaAligner({**opts, **v}).align(query, ref) for name, v in variants.items()}
        corners = image_corners(*query.shape[1::-1])
        at = {name: project_points(np.vstack([r.affine_prior, [0, 0, 1]]), corners) for name, r in res.items()}
        return res, at

    return align
