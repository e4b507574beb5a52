"""A scripted pilot: flies an obstacle course from privileged state, as a person with a gamepad would.

It stands in for the human expert in CI and in the demo. Each step it decides
a desired velocity (towards the goal, around the cylinders, away from the
arena walls), then asks for the roll and pitch (cflib user sense, deg) that
track it, like a pilot leaning the stick. Two things make it human-like:

- reaction delay: the pilot acts on what it saw `reaction_s` ago (a FIFO of
  observations), ~0.15 s for a practised pilot;
- noise: a slowly varying (first-order filtered) stick error of
  `stick_noise_deg`.

Because it tracks a desired velocity from the drone's measured velocity, it
compensates for an injected roll/pitch disturbance the way a person does:
late, and by leaning against the drift.
"""
from __future__ import annotations

import collections
import math
from array import array
from dataclasses import dataclass

import numpy as np

from crazy_safegil.course.body import DRONE_RADIUS_M
from crazy_safegil.course.scene import Scene
from crazy_safegil.errors import UserError
from crazy_safegil.gridpath import cost_to_go
from crazy_safegil.teleop.draws import DrawnAhead

MAX_ROUTE_CELLS = 1_100_000     # a 50 m x 50 m arena (the scene's bound) at 5 cm: the search is bounded


@dataclass(frozen=True)
class PilotStyle:
    cruise_m_s: float = 0.7            # speed the pilot aims for in the open
    preferred_clearance_m: float = 0.35  # the route keeps about this far from surfaces where it can
    hard_clearance_m: float = 0.04      # cells closer than this are not flown through at all
    lookahead_m: float = 0.4            # how far along the route the pilot looks
    # The route ends this far inside the goal box: a pilot flies into the box, not to its edge.
    # Aimed at the edge, a pilot pushed by SAFE-GIL's disturbance circled the box's corner until
    # the episode timed out (5 of 56 guided w11 demonstrations, 3000 frames each).
    goal_inset_m: float = 0.15
    gain_deg_per_m_s: float = 14.0     # stick lean per m/s of velocity error
    max_tilt_deg: float = 15.0
    reaction_s: float = 0.15
    stick_noise_deg: float = 0.8
    noise_tau_s: float = 0.5
    # Stopping in the goal box (the goal is a stop there: course.geometry.reached_goal): the pilot
    # slows for the goal box's middle at this deceleration, then holds it (desired speed
    # hold_gain_per_s x distance), as a person flies in and brakes.
    brake_m_s2: float = 0.6
    hold_gain_per_s: float = 1.0
    # Trimming against a steady push: the integral time of the lean added per velocity error, how
    # fast that trim fades, and its bound.
    trim_tau_s: float = 4.0
    trim_leak_s: float = 8.0
    max_trim_deg: float = 8.0

    @staticmethod
    def drawn(seed: int) -> "PilotStyle":
        """One pilot of the population the demo samples (docs/teleop.md, "Scripted pilots"): each
        seed gives a pilot of its own reaction delay, stick noise, aggressiveness (cruise speed,
        stick gain, braking) and route preference (berth kept from surfaces, how far ahead it
        looks). The ranges span what separates a cautious from a brisk practised pilot; the
        draw uses its own stream of the seed, apart from the stick noise the seed also drives."""
        u = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5717E])).random(len(PILOT_RANGES))
        drawn = {name: round(float(lo + (hi - lo) * v), 4) for (name, (lo, hi)), v in zip(PILOT_RANGES.items(), u)}
        # People adapt their gain to their delay (McRuer's crossover model): a slow pilot leans
        # gently. Without the cap, gain x delay above ~3.5 deg s / (m/s) kept a pilot circling the
        # goal box for the whole episode.
        drawn["gain_deg_per_m_s"] = round(min(drawn["gain_deg_per_m_s"], MAX_GAIN_X_DELAY / drawn["reaction_s"]), 4)
        return PilotStyle(**drawn)


MAX_GAIN_X_DELAY = 3.0     # deg s / (m/s): the largest stick gain x reaction delay of a drawn pilot

# What varies between the demo's pilots (PilotStyle.drawn), uniform within each range; the rest
# of PilotStyle is shared. Simple visual reaction times of people are about 0.15-0.3 s.
PILOT_RANGES = {
    "reaction_s": (0.12, 0.30),             # s
    "stick_noise_deg": (0.4, 1.6),          # deg, the slowly varying stick error
    "cruise_m_s": (0.5, 0.9),               # m/s: aggressiveness
    "gain_deg_per_m_s": (10.0, 18.0),       # deg of lean per m/s of velocity error: aggressiveness
    "brake_m_s2": (0.4, 0.8),               # m/s^2 when stopping in the goal box
    "preferred_clearance_m": (0.25, 0.45),  # m: route preference, the berth it keeps
    "lookahead_m": (0.3, 0.6),              # m: route preference, how much it cuts corners
}


def goal_core(scene: Scene, inset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the goal box shrunk by inset_m on every side (m); a side shorter than
    2 x inset_m shrinks to its middle, so the core is never empty."""
    lo, hi = np.array(scene.goal_lo_m, dtype=float), np.array(scene.goal_hi_m, dtype=float)
    inset = np.minimum(inset_m, (hi - lo) / 2)
    return lo + inset, hi - inset


class CostToGo:
    """The pilot's route knowledge: cost to reach the goal from every 5 cm cell of the arena.

    A Dijkstra field over an 8-connected grid whose step cost grows near cylinders and
    walls, so following its steepest descent goes through the middle of gaps and never
    gets stuck (it has no local minima, unlike a potential field).
    """

    def __init__(self, scene: Scene, style: PilotStyle, radius_m: float, res_m: float = 0.05):
        self.res = res_m
        self.lo = np.array(scene.arena_lo_m, dtype=float)
        self._lo = self.lo.tolist()
        hi = np.array(scene.arena_hi_m, dtype=float)
        self.shape = tuple(int(v) for v in np.ceil((hi - self.lo) / res_m).astype(int) + 1)
        if self.shape[0] * self.shape[1] > MAX_ROUTE_CELLS:
            raise UserError(f"scene {scene.name}: the scripted pilot's route grid would have "
                            f"{self.shape[0] * self.shape[1]:,} cells of {res_m} m (at most {MAX_ROUTE_CELLS:,})")
        gx, gy = np.meshgrid(*(self.lo[i] + res_m * np.arange(self.shape[i]) for i in (0, 1)), indexing="ij")
        clear = np.minimum.reduce([gx - self.lo[0], hi[0] - gx, gy - self.lo[1], hi[1] - gy]) - radius_m
        for c in scene.cylinders:
            clear = np.minimum(clear, np.hypot(gx - c.x_m, gy - c.y_m) - c.radius_m - radius_m)
        self.clearance = clear
        penalty = 1.0 + 8.0 * np.clip((style.preferred_clearance_m - clear) / style.preferred_clearance_m, 0, None)
        blocked = clear < style.hard_clearance_m
        glo, ghi = goal_core(scene, style.goal_inset_m)
        goal = (gx >= glo[0]) & (gx <= ghi[0]) & (gy >= glo[1]) & (gy <= ghi[1]) & ~blocked
        self.cost = cost_to_go(goal, blocked, penalty)
        self._next = self._descent_moves()
        self._tables: dict[int, np.ndarray] = {}
        self._goal_cells = array("b", (self.cost == 0).ravel().astype(np.int8).tobytes())
        self._lookups: dict[int, array] = {}

    def cell(self, xy) -> tuple[int, int]:
        # Python floats, not numpy: this runs twice per 100 Hz step (round() rounds half to even, as np.round).
        i = min(max(int(round((float(xy[0]) - self._lo[0]) / self.res)), 0), self.shape[0] - 1)
        j = min(max(int(round((float(xy[1]) - self._lo[1]) / self.res)), 0), self.shape[1] - 1)
        return i, j

    def at_goal(self, xy) -> bool:
        """True in the cells where the route ends (the goal box's core)."""
        i, j = self.cell(xy)
        return bool(self._goal_cells[i * self.shape[1] + j])

    def carrot(self, xy, distance_m: float) -> np.ndarray:
        """The point `distance_m` down the route from xy (steepest descent on the cost)."""
        return np.array(self.carrot_xy(xy, distance_m))

    def carrot_xy(self, xy, distance_m: float) -> tuple[float, float]:
        """carrot() as Python floats, for the pilot's 100 Hz step (the same arithmetic as lo + res * cell)."""
        i, j = self.cell(xy)
        steps = max(1, int(distance_m / self.res))
        lookup = self._lookups.get(steps)
        if lookup is None:
            # The table as a C array of Python-int elements: indexing an ndarray makes a numpy scalar,
            # several times the cost of the rest of this look-up after the loop's 10 ms sleep.
            lookup = self._lookups[steps] = array("q", self._carrot_cells(steps).astype(np.int64).tobytes())
        i, j = divmod(lookup[i * self.shape[1] + j], self.shape[1])
        return self._lo[0] + self.res * i, self._lo[1] + self.res * j

    def _carrot_cells(self, steps: int) -> np.ndarray:
        """Per cell (flat index), the cell `steps` steepest-descent moves on: the walk done once for
        the whole arena, so the pilot's step is a table lookup."""
        if steps not in self._tables:
            cells = np.arange(self.cost.size)
            for _ in range(steps):
                cells = self._next[cells]
            self._tables[steps] = cells
        return self._tables[steps]

    def _descent_moves(self) -> np.ndarray:
        """The neighbour each cell moves to: the first strictly cheaper of its 8 neighbours in
        (-1, -1) .. (1, 1) order that beats all before it, itself at a minimum."""
        ni, nj = self.shape
        padded = np.full((ni + 2, nj + 2), np.inf)
        padded[1:-1, 1:-1] = self.cost
        best = self.cost.copy()
        index = np.arange(self.cost.size).reshape(ni, nj)
        target = index
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                c = padded[1 + di:1 + di + ni, 1 + dj:1 + dj + nj]
                better = c < best
                best = np.where(better, c, best)
                target = np.where(better, index + di * nj + dj, target)
        return target.reshape(-1)


class ScriptedPilot:
    """Call `command(x, y, vx, vy)` once per control period (m, m/s, world frame)."""

    def __init__(self, scene: Scene, style: PilotStyle = PilotStyle(), seed: int = 0, period_s: float = 0.01,
                 radius_m: float = DRONE_RADIUS_M, route: CostToGo | None = None):
        """route: a CostToGo of this scene, style and radius to reuse (it is the slow part: a grid
        search of the arena)."""
        self.scene = scene
        self.style = style
        self.period_s = period_s
        self.route = route if route is not None else CostToGo(scene, style, radius_m)
        if not np.isfinite(self.route.cost[self.route.cell(scene.start_center_m)]):
            raise UserError(f"scene {scene.name}: the scripted pilot finds no route from the start to the goal "
                            f"(clear of obstacles by {style.hard_clearance_m} m); widen the gaps or move the goal")
        self.rng = np.random.default_rng(seed)
        self._normals = DrawnAhead(self.rng.standard_normal)    # the stick noise; nothing else draws from rng
        # What the pilot saw, (x, y, vx, vy, desired velocity there): the desired velocity is taken
        # when a state is seen, so the delayed command reuses it instead of computing it again.
        self._seen: collections.deque = collections.deque(maxlen=max(1, round(style.reaction_s / period_s)) + 1)
        # Python floats, not numpy arrays: the pilot's step is a few dozen operations on pairs, and
        # numpy's per-call cost on [2] arrays was most of the teleop loop's time in the pilot.
        self._noise = (0.0, 0.0)
        self._trim = (0.0, 0.0)          # (pitch, roll) deg leaned against a steady push
        self._goal = tuple(float(v) for v in scene.goal_center_m)

    @property
    def z_m(self) -> float:
        return self.scene.flight_height_m

    def desired_velocity(self, x: float, y: float) -> tuple[float, float]:
        cx, cy = self.route.carrot_xy((x, y), self.style.lookahead_m)
        dx, dy = cx - x, cy - y
        # libm's hypot, as np.hypot computes it (math.hypot is CPython's own, which need not round
        # the same): abs() of a complex calls hypot() for finite parts, without numpy's per-call cost.
        dist = abs(complex(dx, dy))
        gx, gy = self._goal[0] - x, self._goal[1] - y
        to_goal = abs(complex(gx, gy))
        if dist < 1e-6 or self.route.at_goal((x, y)):     # the route has ended: to the box's middle
            dx, dy, dist = gx, gy, to_goal + 1e-6
        # Slow down for the stop in the goal box's middle, then hold it.
        s = self.style
        speed = min(s.cruise_m_s, math.sqrt(2.0 * s.brake_m_s2 * to_goal), s.hold_gain_per_s * to_goal)
        return dx / dist * speed, dy / dist * speed

    def intent(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """pi*(x): the (roll_deg, pitch_deg) the pilot means at this state, without its reaction
        delay and stick noise. This is the label Algorithm 1 stores, (x, pi*(x)): it depends on
        the recorded state only, so it cannot teach compensation of a disturbance the pilot met
        `reaction_s` earlier."""
        return self._lean(self.desired_velocity(x, y), vx, vy, (0.0, 0.0))

    def command(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float]:
        """The stick the pilot moves this period (cflib `send_setpoint` sense, deg): its intent
        at what it saw `reaction_s` ago, plus the slowly varying stick error."""
        return self.command_and_intent(x, y, vx, vy)[0]

    def command_and_intent(self, x: float, y: float, vx: float, vy: float
                           ) -> tuple[tuple[float, float], tuple[float, float]]:
        """(command(x, y, vx, vy), intent(x, y, vx, vy)), the same numbers, with one desired-velocity
        look-up instead of two: the desired velocity at this state is kept with it, and used again
        when the delayed command reaches it (the teleop loop's step asks for both)."""
        s = self.style
        v_now = self.desired_velocity(x, y)
        self._seen.append((x, y, vx, vy, v_now))
        _, _, vx_seen, vy_seen, v_seen = self._seen[0]       # what the pilot saw reaction_s ago
        a = self.period_s / s.noise_tau_s
        scale = s.stick_noise_deg * math.sqrt(2 / a)
        (z0, z1), (n0, n1) = self._normals.take(2), self._noise
        self._noise = (n0 + a * (scale * z0 - n0), n1 + a * (scale * z1 - n1))
        # The trim: a steady push (SAFE-GIL's disturbance) leaves a lean-per-velocity pilot a
        # standing velocity error; a person leans against it more and more, and lets go as it
        # fades. A leaky integral of the seen velocity error, in the stick only: the label (the
        # intent) stays the state's own command, so the policy learns no compensation.
        k, leak, m = self.period_s / s.trim_tau_s, self.period_s / s.trim_leak_s, s.max_trim_deg
        tp, tr = self._trim
        tp = min(max(tp + k * s.gain_deg_per_m_s * (v_seen[0] - vx_seen) - leak * tp, -m), m)
        tr = min(max(tr - k * s.gain_deg_per_m_s * (v_seen[1] - vy_seen) - leak * tr, -m), m)
        self._trim = (tp, tr)
        stick = self._lean(v_seen, vx_seen, vy_seen, (self._noise[0] + tp, self._noise[1] + tr))
        return stick, self._lean(v_now, vx, vy, (0.0, 0.0))

    def _lean(self, v_des, vx: float, vy: float, noise) -> tuple[float, float]:
        s = self.style
        pitch = s.gain_deg_per_m_s * (v_des[0] - vx) + noise[0]
        roll = -s.gain_deg_per_m_s * (v_des[1] - vy) + noise[1]
        m = s.max_tilt_deg
        return min(max(float(roll), -m), m), min(max(float(pitch), -m), m)
