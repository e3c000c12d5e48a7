"""The config's sections onto the library dataclasses (:mod:`scslam.slam.settings`); ``scslam
run``'s options onto the config are tested in ``tests/scslam/app/test_run_options.py``."""

from __future__ import annotations

import dataclasses

import pytest

from backend.loop_closure import LoopClosureConfig
from backend.mapping import TSDFConfig
from backend.pose_graph import PoseGraphConfig
from frontend.align import AlignConfig
from frontend.epipolar import EpipolarConfig
from frontend.tracker import TrackerConfig
from scslam.config import Config
from scslam.errors import ConfigError
from scslam.slam.settings import (
    loop_closure_config,
    pose_graph_config,
    refine_config,
    tracker_config,
    tsdf_config,
)


def test_config_sections_reach_the_backend_dataclasses():
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.window, cfg.tracker.fb_average = "every", 3, True
    cfg.pose_graph.similarity, cfg.pose_graph.loop_sigmas = True, (0.5,) * 6
    cfg.loops.min_inliers, cfg.loops.ratio = 77, 0.7
    cfg.tsdf.voxel_size, cfg.tsdf.max_depth, cfg.tsdf.min_observations = 0.25, None, 2
    cfg.tracker.refine, cfg.tracker.direct.points, cfg.tracker.direct.iterations = "direct", 1234, (3, 2)
    mapped = [(cfg.tracker, tracker_config(cfg), TrackerConfig), (cfg.pose_graph, pose_graph_config(cfg), PoseGraphConfig),
              (cfg.loops, loop_closure_config(cfg), LoopClosureConfig), (cfg.tsdf, tsdf_config(cfg), TSDFConfig)]
    for section, target, library in mapped:
        assert isinstance(target, library), library.__name__
        for f in dataclasses.fields(library):
            if f.name != "seed":  # the loops' RANSAC seed is runtime.seed (below)
                assert getattr(target, f.name) == getattr(section, f.name), f.name
    got = tracker_config(cfg), pose_graph_config(cfg), loop_closure_config(cfg), tsdf_config(cfg)
    assert (got[0].window, got[0].fb_average, got[1].similarity, got[1].loop_sigmas) == (3, True, True, (0.5,) * 6)
    assert (got[2].min_inliers, got[2].ratio, got[3].voxel_size, got[3].max_depth) == (77, 0.7, 0.25, None)
    assert loop_closure_config(cfg).seed == cfg.runtime.seed
    align = refine_config(cfg)
    assert isinstance(align, AlignConfig) and (align.points, tuple(align.iterations)) == (1234, (3, 2))
    cfg.tracker.refine, cfg.tracker.epipolar.scale, cfg.tracker.epipolar.features = "epipolar", "posenet", 321
    cfg.tracker.epipolar.lk_window, cfg.tracker.epipolar.ransac_threshold, cfg.tracker.epipolar.min_parallax = 13, 0.7, 2.5
    epi = refine_config(cfg)
    assert isinstance(epi, EpipolarConfig)
    assert (epi.scale, epi.features, epi.lk_window, epi.ransac_threshold, epi.min_parallax) == ("posenet", 321, 13, 0.7, 2.5)
    cfg.tracker.refine = "none"
    assert refine_config(cfg) is None

def test_bad_section_values_name_the_key():
    cfg = Config()
    cfg.tsdf.every = 0
    with pytest.raises(ConfigError, match="tsdf.every"):
        tsdf_config(cfg)
    cfg = Config()
    cfg.tsdf.voxel_size = -1.0
    with pytest.raises(ConfigError, match="tsdf.voxel_size"):
        tsdf_config(cfg)
