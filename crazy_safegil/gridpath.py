"""Shortest paths on a 2-D grid: the cost to reach a goal set from every cell.

Shared by the Dubins study's geodesic cost-to-go (experts' terminal cost) and the
scripted pilot's route over a Crazyflie course.
"""
from __future__ import annotations

import heapq
import math

import numpy as np


def cost_to_go(goal: np.ndarray, blocked: np.ndarray, penalty: np.ndarray | None = None,
               cell_m: float = 1.0) -> np.ndarray:
    """8-connected Dijkstra from the `goal` cells; blocked cells are never entered.

    A step of length L cells costs cell_m * L, times the mean `penalty` of its two cells when
    one is given (so a route can prefer clearance). Unreachable cells stay inf."""
    nx, ny = goal.shape
    cost = np.full(goal.shape, np.inf)
    heap = [(0.0, int(i), int(j)) for i, j in zip(*np.nonzero(goal))]
    for _, i, j in heap:
        cost[i, j] = 0.0
    heapq.heapify(heap)
    steps = [(di, dj, cell_m * math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while heap:
        c, i, j = heapq.heappop(heap)
        if c > cost[i, j]:
            continue
        for di, dj, w in steps:
            a, b = i + di, j + dj
            if 0 <= a < nx and 0 <= b < ny and not blocked[a, b]:
                nc = c + (w if penalty is None else w * 0.5 * (penalty[i, j] + penalty[a, b]))
                if nc < cost[a, b]:
                    cost[a, b] = nc
                    heapq.heappush(heap, (nc, a, b))
    return cost
