"""Next-best-view exploration (thesis ch. 6): ground grids, visibility, the planner,
the closed exploration loop, the global quality Q (eq. 6.5) and the policy study.

Public names load lazily from their modules (PEP 562), so importing the package is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ALPHA_POLICIES": "policies",
    "BASELINES": "policies",
    "COST_LETHAL": "grids",
    "COST_UNKNOWN": "grids",
    "DEFAULT_ALPHA": "planner",
    "DEFAULT_HEIGHT_BAND": "grids",
    "D_GRID": "study",
    "Decision": "policies",
    "ExploreConfig": "exploration",
    "GroundGrid": "grids",
    "MapQuality": "map_quality",
    "MapView": "exploration",
    "NBVPlanner": "planner",
    "POLICIES": "policies",
    "PlannerConfig": "planner",
    "Policy": "policies",
    "S0_FLOOR": "policies",
    "STAT_POLICIES": "policies",
    "ScoreContext": "policies",
    "SensorGeometry": "visibility",
    "UNIFORM_TOLERANCE": "policies",
    "VISIBILITY_THRESHOLD": "visibility",
    "Visible": "policies",
    "all_neighbours_free": "grids",
    "best_alpha": "study",
    "blocking_mask": "visibility",
    "check_bbox": "grids",
    "check_bbox_xy": "grids",
    "check_exploration_setup": "study",
    "costmap_bfs": "grids",
    "curve_bands": "study",
    "discovered_ratio": "grids",
    "exploration_box": "exploration",
    "frontier_cells": "grids",
    "ground_grid": "grids",
    "ground_masks": "grids",
    "inside_margin": "grids",
    "offset_stencil": "visibility",
    "planner_config": "exploration",
    "policy_summary": "study",
    "policy_tasks": "study",
    "reached_curve": "study",
    "resample_curve": "study",
    "run_exploration": "exploration",
    "run_rows": "study",
    "surprisal_gain": "policies",
    "visible_cuboids": "visibility",
    "world_entries": "study",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
