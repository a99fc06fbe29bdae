"""Point-cloud geometry shared by the runtime, training and the baselines: the reference cloud
fused from labelled views, and the bench-plane segmentation of the classical pipeline."""

from posevox.geometry.bench import (
    BenchPlane,
    Segment,
    SegmentConfig,
    bench_plane,
    fit_bench_plane,
    segment_object,
)
from posevox.geometry.reference import Reference, fuse_views, read_reference, write_reference

__all__ = [
    "BenchPlane",
    "Reference",
    "Segment",
    "SegmentConfig",
    "bench_plane",
    "fit_bench_plane",
    "fuse_views",
    "read_reference",
    "segment_object",
    "write_reference",
]
