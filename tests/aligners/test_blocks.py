"""Features of a large image by blocks: a window's cut-out against the window extracted alone, on real imagery."""

import pickle

import numpy as np
import pytest
from scipy.spatial import cKDTree

from geoloc.aligners.blocks import EDGE, BlockFeatures
from geoloc.aligners.classical import OrbAligner, SiftAligner, SiftNNAligner


@pytest.fixture(scope="module")
def scene(s2_path):
    """A real 8-bit image: the Sentinel-2 sample's red band as the pipelines prepare it."""
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image

    return prepare_image(GeoRaster.open(s2_path)).image[:900, :900]


def _reader(image, reads=None):
    def read(col, row, width, height):
        if reads is not None:
            reads.append((col, row, width, height))
        return image[row : row + height, col : col + width], np.ones((height, width), bool)

    return read


def _shared(alone, cut):
    """Share of ``alone``'s keypoints that ``cut`` has at the same place with the same descriptor (SIFT repeats a
    place once per dominant orientation: the best of the co-located ones counts)."""
    tree = cKDTree(cut.keypoints)
    same = [
        max((float(alone.descriptors[i] @ cut.descriptors[j]) for j in near), default=0.0) > 0.99
        for i, near in enumerate(tree.query_ball_point(alone.keypoints, 0.05))
    ]
    return float(np.mean(same))


def test_a_window_cut_out_of_blocks_has_the_features_of_the_window_alone(scene):
    """Blocks of 256 px with a 64 px margin; a 400 px window over four of them: nearly every keypoint of the
    window extracted alone is there, with the same descriptor (the rest sit near the window's edges, where the
    window alone sees a replicated border), none within the detector's border of its edges, in the window's own
    pixels, and the budget keeps the strongest."""
    al = SiftAligner({"max_keypoints": 600})
    blocks = BlockFeatures(al, _reader(scene), (scene.shape[1], scene.shape[0]), block=256, margin=64)
    col, row = 180, 230
    window = scene[row : row + 400, col : col + 400]
    alone = al.extract(window)
    cut = blocks.window(col, row, 400, 400)
    assert cut.image_size == (400, 400) and len(cut) == 600 == len(alone)
    assert _shared(alone, cut) > 0.85
    assert (cut.keypoints >= EDGE).all() and (cut.keypoints <= 399 - EDGE).all()
    everything = BlockFeatures(SiftAligner({"max_keypoints": 10**6}), _reader(scene), (900, 900), block=256)
    every = everything.window(col, row, 400, 400)
    assert len(every) > 600 and cut.scores.min() >= np.sort(every.scores)[-600]


def test_each_block_is_read_once_and_masked_pixels_keep_their_distance(scene):
    """Two overlapping windows read each block once; where the window's mask is invalid, no keypoint lies within
    half its diameter of an invalid pixel's centre (to the half pixel its position is rounded by)."""
    reads = []
    blocks = BlockFeatures(SiftAligner(), _reader(scene, reads), (900, 900), block=256, margin=64)
    blocks.window(0, 0, 500, 500)
    first = len(reads)
    assert first == 4  # blocks (0..1) × (0..1)
    mask = np.ones((500, 500), bool)
    mask[:, 300:] = False
    cut = blocks.window(10, 20, 500, 500, mask)
    assert len(reads) == first + 2  # the third column of blocks only
    assert len(cut) and (cut.keypoints[:, 0] + cut.extra["diameter"] / 2 <= 300.5).all()


def test_only_detectors_with_local_features_come_in_blocks(scene):
    """ORB (a budget per pyramid level) and SIFT-NN on its min–max stretched image depend on the whole image;
    SIFT-NN without the stretch is SIFT's detector."""
    for aligner in (OrbAligner(), SiftNNAligner()):
        assert aligner.block_detector() is None
        with pytest.raises(ValueError, match="whole image"):
            BlockFeatures(aligner, _reader(scene), (900, 900))
    assert SiftNNAligner({"minmax_gray": False}).block_detector() is not None


def test_a_tile_cuts_its_crops_out_of_blocks_and_pickles_without_them(tmp_path, scene):
    """An 8-bit tile gives a window's features from its blocks and pickles without them (a worker extracts its
    own); a 16-bit tile gives none, since each of its crops is stretched on its own."""
    import rasterio
    from affine import Affine

    from geoloc.uav.tiles import open_tile

    paths = {}
    for dtype, data in (("uint8", scene), ("uint16", scene.astype(np.uint16) * 40)):
        paths[dtype] = tmp_path / f"{dtype}.tif"
        with rasterio.open(
            paths[dtype],
            "w",
            driver="GTiff",
            width=900,
            height=900,
            count=1,
            dtype=dtype,
            crs="EPSG:32633",
            transform=Affine(10, 0, 500000, 0, -10, 4000000),
        ) as dst:
            dst.write(data, 1)
    tile = open_tile(paths["uint8"], [])
    mask = np.ones((300, 300), bool)
    cut = tile.window_features(SiftAligner(), (100, 200, 300, 300), mask)
    alone = SiftAligner().extract(scene[200:500, 100:400])
    assert _shared(alone, cut) > 0.85
    again = pickle.loads(pickle.dumps(tile))
    assert again._features == {} and again.name == tile.name
    assert open_tile(paths["uint16"], []).window_features(SiftAligner(), (100, 200, 300, 300), mask) is None
