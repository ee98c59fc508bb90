"""Vision: colour-blob segmentation in log-polar images and stereo triangulation (thesis Sec. 3.2.4)."""

from vmtorch.vision.segmentation import (
    Blob,
    BlobNotFoundError,
    ColorSpec,
    FullImageSegmenter,
    LogPolarSegmenter,
    build_segmenter,
    color_mask,
    color_specs_from_config,
)
from vmtorch.vision.stereo import (
    DegenerateStereoError,
    StereoEstimate,
    projection_matrix_cv,
    triangulate,
    triangulate_torch,
)

__all__ = [
    "Blob",
    "BlobNotFoundError",
    "ColorSpec",
    "FullImageSegmenter",
    "LogPolarSegmenter",
    "build_segmenter",
    "color_mask",
    "color_specs_from_config",
    "DegenerateStereoError",
    "StereoEstimate",
    "projection_matrix_cv",
    "triangulate",
    "triangulate_torch",
]
