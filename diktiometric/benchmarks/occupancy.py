"""SONMAP and PP speed: one 24-sonar ring update at 5 cm cells (goal <= 1 ms) and one A* plan
on a 200 x 200 grid (goal <= 20 ms).

The ring updates replay the sonar readings of ``fig3``'s built-in route (seed 1, true poses)
into a 5 cm grid, cycling through them. The plans run on 200 x 200 grids of 5 cm (10 m x 10 m),
corner to corner: an empty grid, a seeded cluttered one (rectangular obstacles, inflated by the
robot's radius, near-obstacle cost on), and a maze of walls with alternating gaps (the worst
case: the search must visit most of the grid). Plan times exclude building the costmap, which
is timed on its own (``costmap_200x200_for_*``). ``astar_*`` is PP's A* (``method="astar"``:
Dijkstra on heuristic-reduced costs in scipy's compiled loop, under a doubling bound; its
``expanded`` counts the cells reached over all its rounds), ``astar_python_*`` the first
round's pure-Python A*, ``dijkstra_scipy_*`` scipy's plain Dijkstra over the whole grid.
"""

from __future__ import annotations

import numpy as np

from diktiometric.benchmarks import time_ms

UPDATE_GOAL_MS = 1.0
PLAN_GOAL_MS = 20.0


def _cluttered(rng: np.random.Generator, n: int = 200) -> np.ndarray:
    p = np.full((n, n), 0.05)
    for _ in range(40):
        r, c = rng.integers(5, n - 25, 2)
        h, w = rng.integers(3, 20, 2)
        p[r : r + h, c : c + w] = 0.95
    p[:12, :12] = 0.05  # keep the corners open for the start and the goal
    p[-12:, -12:] = 0.05
    return p


def _maze(n: int = 200) -> np.ndarray:
    p = np.full((n, n), 0.05)
    for k, c in enumerate(range(20, n - 10, 20)):
        p[:, c : c + 2] = 0.95
        gap = slice(n - 20, n) if k % 2 == 0 else slice(0, 20)
        p[gap, c : c + 2] = 0.05
    return p


def run(repeats: int = 200) -> dict:
    from diktiometric.planner import PlannerConfig, build_costmap, plan
    from diktiometric.runners.simulate import observations_of
    from diktiometric.sonmap.occupancy import (
        GridSpec,
        OccupancyGrid,
        SonarModel,
        sonar_logodds_update,
    )
    from sensors.world import resolve_world

    world = resolve_world("fig3")
    observations = observations_of(world, seed=1)
    spec = GridSpec.for_world(world, 0.05)
    figures: dict = {"world": "fig3", "resolution_m": 0.05, "grid_shape": list(spec.shape)}

    for name, model in (
        ("sonar_update_24", SonarModel()),
        ("sonar_update_24_unconditioned", SonarModel(condition_arc=False)),
        ("sonar_update_24_elfes_model", SonarModel.elfes()),
    ):
        grid = OccupancyGrid(spec, model)
        k = iter(range(10**9))

        def one_update(grid=grid, k=k):
            obs = observations[next(k) % len(observations)]
            grid.update_sonar(obs.true_pose, obs.sonar)

        figures[name] = {**time_ms(one_update, repeats), "goal_ms": UPDATE_GOAL_MS}

    touched = [sonar_logodds_update(spec, o.true_pose, o.sonar)[0].size for o in observations[:40]]
    figures["cells_touched_per_update_mean"] = float(np.mean(touched))

    pspec = GridSpec((0.0, 0.0), 0.05, (200, 200))
    start, goal = (0.3, 0.3), (9.7, 9.7)
    config = PlannerConfig(robot_radius_m=0.25)
    plan_repeats = max(5, repeats // 10)
    for name, prob in (
        ("astar_200x200_empty", np.full((200, 200), 0.05)),
        ("astar_200x200_cluttered", _cluttered(np.random.default_rng(0))),
        ("astar_200x200_maze", _maze()),
    ):
        costmap = build_costmap(prob, pspec, config)
        result = plan(costmap, start, goal)
        figures[name] = {
            **time_ms(lambda c=costmap: plan(c, start, goal), plan_repeats, warmup=1),
            "goal_ms": PLAN_GOAL_MS,
            "reachable": result.reachable,
            "expanded": result.expanded,
            "path_length_m": result.length_m if result.reachable else None,
        }
        slow = plan(costmap, start, goal, "astar-python")
        figures[name.replace("astar", "astar_python")] = {
            **time_ms(lambda c=costmap: plan(c, start, goal, "astar-python"), plan_repeats, 1),
            "goal_ms": PLAN_GOAL_MS,
            "expanded": slow.expanded,
            "cost_equal": bool(abs(slow.cost - result.cost) <= 2e-4 * max(result.cost, 1e-9))
            if result.reachable
            else None,
            "note": "the first round's A*, pure Python heapq",
        }
        figures[name.replace("astar", "dijkstra_scipy")] = {
            **time_ms(lambda c=costmap: plan(c, start, goal, "dijkstra"), plan_repeats, 1),
            "goal_ms": PLAN_GOAL_MS,
            "note": "same moves and costs, compiled, whole grid; graph built once per costmap",
        }
    cluttered = _cluttered(np.random.default_rng(0))
    # The near-obstacle cost weakens the octile heuristic (cells cost up to 3x near walls):
    # without it, the search closes far fewer cells.
    plain = build_costmap(cluttered, pspec, PlannerConfig(robot_radius_m=0.25, near_cost=0.0))
    result = plan(plain, start, goal)
    figures["astar_200x200_cluttered_no_near_cost"] = {
        **time_ms(lambda: plan(plain, start, goal), plan_repeats, warmup=1),
        "goal_ms": PLAN_GOAL_MS,
        "reachable": result.reachable,
        "expanded": result.expanded,
        "path_length_m": result.length_m if result.reachable else None,
    }
    # A new costmap with the padded lists A* reads (what a replan after a grid update pays).
    figures["costmap_200x200_for_astar"] = time_ms(
        lambda: build_costmap(cluttered, pspec, config, reuse=False).graph(), plan_repeats, warmup=1
    )
    figures["costmap_200x200_for_astar_python"] = time_ms(
        lambda: build_costmap(cluttered, pspec, config, reuse=False).search_lists(),
        plan_repeats,
        warmup=1,
    )
    figures["costmap_200x200_for_dijkstra"] = time_ms(
        lambda: build_costmap(cluttered, pspec, config, reuse=False).graph(), plan_repeats, warmup=1
    )
    return figures
