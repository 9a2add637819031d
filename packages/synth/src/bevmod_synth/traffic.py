"""Traffic like KITTI's city drives: queues in the lanes, parked cars, cyclists and pedestrians.

Each lane holds a platoon that follows Newell's model, so a queue forms behind
a vehicle that stops and dissolves one vehicle after another when it starts.
A drive may have a pedestrian crossing with a stop line: while its light is
red, the platoons stop at the line (vehicles that can no longer stop go on)
and pedestrians and cyclists cross. The ego vehicle is one member of the
platoon in its lane, so it cruises, slows, queues and starts like the others.
Parked cars line the kerbs; pedestrians walk, stand and wait on the pavements.
Pedestrians are placed by rejection: a candidate that would touch anyone at any
moment is drawn again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevmod_synth.motion import Motion, Profile, Track, across_road, along_road, standing
from bevmod_synth.objects import ObjectModel, sample_object, sample_vehicle_type
from bevmod_synth.road import Road

EGO_START_S = 90.0  # where the ego would be at frame 0 if nothing held it up (road begins at s = 0)
EGO_SIZE_LW = (4.8, 1.9)  # KITTI's recording car, a VW Passat estate
HISTORY_S = 80.0  # profiles start this long before frame 0, so a queue's last car has a past
_CHECK_DT = 0.05  # s between the instants at which pedestrians are checked against everyone


@dataclass(frozen=True)
class Junction:
    """A zebra crossing at ``s`` with a stop line each side; red for the road's traffic in [red_from, red_until)."""

    s: float
    red_from: float
    red_until: float
    stop_gap: float = 3.5  # m from the crossing's centre to each stop line

    def stop_line_s(self, direction: int) -> float:
        """Where traffic going ``direction`` (+1 towards increasing s) stops, on the centreline."""
        return self.s - direction * self.stop_gap


@dataclass(frozen=True)
class AlongRoad:
    motion: Motion
    direction: int
    d: float

    def at(self, road: Road, times: np.ndarray) -> Track:
        return along_road(road, self.motion, self.direction, self.d, times)


@dataclass(frozen=True)
class AcrossRoad:
    s: float
    motion: Motion
    direction: int
    d_start: float

    def at(self, road: Road, times: np.ndarray) -> Track:
        return across_road(road, self.s, self.motion, self.direction, self.d_start, times)


@dataclass(frozen=True)
class Standing:
    x: float
    y: float
    yaw: float

    def at(self, road: Road, times: np.ndarray) -> Track:
        return standing(self.x, self.y, self.yaw, len(times))


Placement = AlongRoad | AcrossRoad | Standing


@dataclass(frozen=True)
class Agent:
    """A road user: what it looks like, what it does (for the record), and where it is when."""

    model: ObjectModel
    behaviour: str  # driving, parked, walking, standing, crossing
    placement: Placement


@dataclass(frozen=True)
class EgoPath:
    """The ego's path: its platoon motion along the road, in lane, weaving a little with distance."""

    motion: Motion
    d: float
    weave_amplitude: float
    weave_wavelength: float
    weave_phase: float

    def planar(self, road: Road, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) of the ego at ``times``: yaw is the heading of its path, weave included."""
        s = road.lane_s(self.motion.u(times), self.d)
        k = 2 * np.pi / self.weave_wavelength
        d = self.d + self.weave_amplitude * np.sin(k * s + self.weave_phase)
        slope = self.weave_amplitude * k * np.cos(k * s + self.weave_phase)
        x, y, heading = road.place(s, d)
        return x, y, heading + np.arctan(slope / (1.0 - road.curvature(s) * d))

    def speed(self, times: np.ndarray) -> np.ndarray:
        """Speed along the lane (the weave adds a negligible share)."""
        return self.motion.speed(times)


@dataclass(frozen=True)
class Traffic:
    ego: EgoPath
    agents: list[Agent]
    junction: Junction | None
    span: tuple[float, float]  # the stretch of road (s) the drive can see


def sample_traffic(rng: np.random.Generator, road: Road, duration: float) -> Traffic:
    """Everyone on the road for a drive of ``duration`` seconds starting at t = 0."""
    sec = road.section
    t0, t1 = -HISTORY_S, duration + 1.0
    junction = None
    if rng.random() < 0.7:
        # ahead of where the ego would be, at most as far as it would drive; red around the time it gets there
        s = EGO_START_S + float(rng.uniform(10.0, 25.0 + 8.0 * duration))
        red_from = float(rng.uniform(-20.0, max(0.7 * duration, 0.0)))
        junction = Junction(s, red_from, red_from + float(rng.uniform(12.0, 45.0)))
    ego_lane = int(rng.integers(sec.lanes))
    # the ego's lane first: where the ego is (a stop on its way may have held it back) places everyone else
    lanes = [(1, ego_lane)] + [(dr, ln) for dr in (1, -1) for ln in range(sec.lanes) if (dr, ln) != (1, ego_lane)]
    agents: list[Agent] = []
    ego: EgoPath | None = None
    ego_s = EGO_START_S
    for direction, index in lanes:
        d = -direction * sec.lane_centre(index)
        outer = index == sec.lanes - 1
        leader_type = "Cyclist" if outer and rng.random() < 0.12 else sample_vehicle_type(rng)
        count = int(rng.integers(2, 10))
        if direction < 0:  # oncoming traffic passes by: a longer drive meets more of it
            count += int(duration * rng.uniform(0.3, 1.0))
        models = [sample_object(rng, leader_type)] + [
            sample_object(rng, sample_vehicle_type(rng)) for _ in range(count)
        ]
        v0 = float(rng.uniform(3.0, 6.0)) if leader_type == "Cyclist" else float(rng.uniform(7.0, 13.5))
        if ego is None:
            ahead = min(int(rng.integers(0, 5)) if rng.random() < 0.85 else 0, count)
            lengths = [m.size_lwh[0] for m in models]
            lengths.insert(ahead, EGO_SIZE_LW[0])
            ego_d = d + float(rng.normal(0, 0.1))
            lane = _Lane(road, 1, ego_d)
            motions = _platoon(rng, lengths, v0, junction, lane, t0, t1, anchor=(ahead, EGO_START_S), free_events=True)
            ego_motion = motions.pop(ahead)
            weave = (float(rng.uniform(0.03, 0.15)), float(rng.uniform(60.0, 160.0)), float(rng.uniform(0, 2 * np.pi)))
            ego = EgoPath(ego_motion, ego_d, *weave)
            ego_s = float(road.lane_s(ego_motion.u(0.0), ego_d))
        else:
            lane = _Lane(road, direction, d)
            start = (0, ego_s + float(rng.uniform(-20.0, 70.0)))
            motions = _platoon(rng, [m.size_lwh[0] for m in models], v0, junction, lane, t0, t1, anchor=start)
        for model, motion in zip(models, motions, strict=True):
            offset = float(np.clip(rng.normal(0, 0.12), -0.25, 0.25))  # in lane: clear of the next lane and the kerb
            agents.append(Agent(model, "driving", AlongRoad(motion, direction, lane.d + offset)))
    assert ego is not None
    for direction in (1, -1) if sec.bike_lane > 0 else ():
        models = [sample_object(rng, "Cyclist") for _ in range(int(rng.integers(0, 3)))]
        if models:
            start = (0, ego_s + float(rng.uniform(-10.0, 60.0)))
            lengths = [m.size_lwh[0] for m in models]
            lane = _Lane(road, direction, -direction * (sec.lanes_edge + sec.bike_lane / 2))
            motions = _platoon(
                rng, lengths, float(rng.uniform(3.0, 6.5)), junction, lane, t0, t1, start, tau=(3.0, 12.0)
            )
            agents += [
                Agent(m, "driving", AlongRoad(mo, direction, lane.d)) for m, mo in zip(models, motions, strict=True)
            ]
    travel = float(road.lane_s(ego.motion.u(duration), ego.d)) - ego_s
    span = (ego_s - 100.0, ego_s + travel + 250.0)
    agents += _parked(rng, road, junction, ego_s, travel)
    people = _pedestrians(rng, road, junction, duration, ego_s, travel)
    agents += _place_without_contact(rng, road, ego, agents, people, duration)
    return Traffic(ego, agents, junction, span)


def _platoon(
    rng: np.random.Generator,
    lengths: list[float],
    v0: float,
    junction: Junction | None,
    lane: _Lane,
    t0: float,
    t1: float,
    anchor: tuple[int, float],
    tau: tuple[float, float] = (0.9, 2.6),
    free_events: bool = False,
) -> list[Motion]:
    """Newell platoon of vehicles of ``lengths`` (front first) in ``lane``; member ``anchor[0]`` is at s = anchor[1] at t = 0."""
    n = len(lengths)
    taus = np.concatenate([[0.0], rng.uniform(*tau, n - 1)])
    taus[1:][rng.random(n - 1) < 0.2] *= 3.0  # gaps in the stream
    deltas = np.concatenate(
        [[0.0], (np.array(lengths[:-1]) + np.array(lengths[1:])) / 2 + rng.uniform(1.5, 3.5, n - 1)]
    )
    T, D = np.cumsum(taus), np.cumsum(deltas)
    events: list[tuple[float, float, float]] = []
    if free_events and junction is None and rng.random() < 0.5:  # the stream slows down for a while
        when = float(rng.uniform(-5.0, t1))
        events = [
            (when, float(rng.uniform(0.0, 0.6)) * v0, float(rng.uniform(1.0, 2.5))),
            (when + float(rng.uniform(2, 8)), v0, 1.5),
        ]
    free = Profile.drive(v0, events, t0, t1)
    k, u_k = anchor[0], lane.u(anchor[1])
    lead = Motion(free)
    lead = Motion(free, 0.0, u_k - float(lead.follower(T[k], D[k]).u(0.0)))
    motions = [lead.follower(T[i], D[i]) for i in range(n)]
    if junction is None:
        return motions
    u_line = lane.u(junction.stop_line_s(lane.direction)) - np.array(lengths) / 2  # fronts at the line
    arrive = np.array([_arrival(m, u) for m, u in zip(motions, u_line, strict=True)])
    can_stop = arrive >= junction.red_from + v0 / 7.0  # could brake at 3.5 m/s² when the light turned
    if not can_stop.any():
        return motions
    g = int(np.argmax(can_stop))
    if arrive[g] >= junction.red_until:
        return motions
    brake = max(float(rng.uniform(1.5, 3.0)), v0 / (2 * max(arrive[g] - junction.red_from, 1e-3)))
    go = junction.red_until + float(rng.uniform(0.3, 1.5))
    profile = Profile.drive(
        v0, [(arrive[g] - v0 / (2 * brake), 0.0, brake), (go, v0, float(rng.uniform(1.2, 2.5)))], t0, t1
    )
    stopper = Motion(profile, 0.0, u_line[g] - float(profile.distance(go)))
    for i in range(g, n):
        motions[i] = stopper.follower(T[i] - T[g], D[i] - D[g])
    return motions


@dataclass(frozen=True)
class _Lane:
    """A lane's path: its offset ``d`` and direction; u is the distance travelled along it."""

    road: Road
    direction: int
    d: float

    def u(self, s: float) -> float:
        """The travel coordinate of the lane's point beside centreline position ``s``."""
        return self.direction * float(self.road.lane_u(s, self.d))


def _arrival(motion: Motion, u: float) -> float:
    return motion.delay + motion.profile.time_at(u - motion.offset)


def _parked(
    rng: np.random.Generator, road: Road, junction: Junction | None, ego_s: float, travel: float
) -> list[Agent]:
    """Vehicles along both kerbs, facing the traffic of their side, clear of the crossing."""
    sec = road.section
    if sec.parking <= 0:
        return []
    agents = []
    for direction in (1, -1):
        density = float(rng.uniform(0.3, 0.95))
        s, end = ego_s - 35.0 + float(rng.uniform(0, 6)), ego_s + travel + 110.0
        while s < end:
            if rng.random() > density:
                s += float(rng.uniform(3.0, 15.0))
                continue
            model = sample_object(rng, sample_vehicle_type(rng))
            l = model.size_lwh[0]
            centre = s + l / 2
            if junction is None or abs(centre - junction.s) > 9.0 + l / 2:
                d = -direction * (sec.bike_edge + sec.parking / 2 + float(rng.uniform(-0.2, 0.15)))
                x, y, heading = road.place(centre, d)
                yaw = float(heading[0]) + (0.0 if direction > 0 else np.pi) + float(rng.normal(0, np.deg2rad(2.0)))
                agents.append(Agent(model, "parked", Standing(float(x[0]), float(y[0]), yaw)))
            s += l + float(rng.uniform(0.7, 3.5))
    return agents


def _pavement_d(rng: np.random.Generator, road: Road, side: int) -> float:
    """An offset on the pavement of ``side`` (+1 left, -1 right), clear of the tree and lamp line by the kerb."""
    sec = road.section
    inner = sec.road_edge + sec.kerb + 1.2
    return side * float(rng.uniform(inner, max(inner, sec.pavement_edge - 0.4)))


def _pedestrians(
    rng: np.random.Generator, road: Road, junction: Junction | None, duration: float, ego_s: float, travel: float
) -> list[list[Agent]]:
    """Candidates for each pedestrian (or crossing cyclist): a list of alternatives, tried in turn."""
    t0, t1 = -HISTORY_S, duration + 1.0
    lo, hi = ego_s - 10.0, ego_s + travel + 70.0
    people: list[list[Agent]] = []

    def walker() -> Agent:
        direction = int(rng.choice([-1, 1]))
        v0 = float(rng.uniform(0.9, 1.6))
        events = []
        if rng.random() < 0.25:  # stops to look at something, then walks on
            when = float(rng.uniform(-10.0, duration))
            events = [(when, 0.0, 2.0), (when + float(rng.uniform(2.0, 10.0)), v0, 1.0)]
        motion = Motion(Profile.drive(v0, events, t0, t1), 0.0, direction * float(rng.uniform(lo, hi)))
        side = int(rng.choice([-1, 1]))
        return Agent(
            sample_object(rng, "Pedestrian"), "walking", AlongRoad(motion, direction, _pavement_d(rng, road, side))
        )

    def stander() -> Agent:
        side = int(rng.choice([-1, 1]))
        x, y, _ = road.place(float(rng.uniform(lo, hi)), _pavement_d(rng, road, side))
        return Agent(
            sample_object(rng, "Pedestrian"),
            "standing",
            Standing(float(x[0]), float(y[0]), float(rng.uniform(-np.pi, np.pi))),
        )

    for _ in range(int(rng.poisson(2.5 + travel / 30.0))):
        people.append([walker() for _ in range(8)])
    for _ in range(int(rng.poisson(0.8 + travel / 100.0))):
        people.append([stander() for _ in range(8)])
    if junction is not None:
        for _ in range(int(rng.integers(0, 5))):
            people.append([_crosser(rng, road, junction, t0, t1) for _ in range(8)])
    return people


def _crosser(rng: np.random.Generator, road: Road, junction: Junction, t0: float, t1: float) -> Agent:
    """Waits at the kerb, crosses on the zebra while the road has red, then stands on the far side."""
    sec = road.section
    side = int(rng.choice([-1, 1]))
    cyclist = rng.random() < 0.25
    d_start = side * (sec.road_edge + float(rng.uniform(0.3, 1.4)))
    d_end = -side * (sec.road_edge + sec.kerb + float(rng.uniform(0.6, 2.0)))
    v0 = float(rng.uniform(2.5, 4.0)) if cyclist else float(rng.uniform(1.0, 1.7))
    go = junction.red_from + float(rng.uniform(1.5, 6.0))
    walk = abs(d_end - d_start)
    arrive = go + v0 / 3.0 + walk / v0
    profile = Profile.drive(0.0, [(go, v0, 1.5 if not cyclist else 2.0), (arrive, 0.0, 1.5)], t0, t1)
    motion = Motion(profile)
    s = junction.s + float(rng.uniform(-1.6, 1.6))
    model = sample_object(rng, "Cyclist" if cyclist else "Pedestrian")
    return Agent(model, "crossing", AcrossRoad(s, motion, -side, d_start))


def _place_without_contact(
    rng: np.random.Generator, road: Road, ego: EgoPath, placed: list[Agent], people: list[list[Agent]], duration: float
) -> list[Agent]:
    """Keep, for each person, the first candidate that touches no one (ego included) at any checked instant."""
    times = np.arange(0.0, duration + _CHECK_DT, _CHECK_DT)
    x, y, yaw = ego.planar(road, times)
    ego_track = Track(x, y, yaw, ego.speed(times))
    footprints = [(ego_track, EGO_SIZE_LW)] + [(a.placement.at(road, times), a.model.size_lwh[:2]) for a in placed]
    kept = []
    for candidates in people:
        for agent in candidates:
            track = agent.placement.at(road, times)
            lw = agent.model.size_lwh[:2]
            if not any(_touch(track, lw, other, other_lw) for other, other_lw in footprints):
                kept.append(agent)
                footprints.append((track, lw))
                break
    return kept


def _touch(a: Track, a_lw, b: Track, b_lw, margin: float = 0.4) -> bool:
    """Whether two footprints (grown by ``margin``) overlap at any instant: separating-axis test."""
    reach = 0.5 * (np.hypot(*a_lw) + np.hypot(*b_lw)) + margin
    near = np.hypot(a.x - b.x, a.y - b.y) < reach
    if not near.any():
        return False
    ax, ay, ayaw, bx, by, byaw = a.x[near], a.y[near], a.yaw[near], b.x[near], b.y[near], b.yaw[near]
    centre = np.stack([bx - ax, by - ay], axis=1)
    axes = [np.stack([np.cos(v), np.sin(v)], axis=1) for v in (ayaw, ayaw + np.pi / 2, byaw, byaw + np.pi / 2)]
    overlap = np.ones(len(ax), dtype=bool)
    for axis in axes:
        ra = _radius(ayaw, a_lw, axis) + margin / 2
        rb = _radius(byaw, b_lw, axis) + margin / 2
        overlap &= np.abs(np.einsum("ij,ij->i", centre, axis)) <= ra + rb
    return bool(overlap.any())


def _radius(yaw: np.ndarray, lw, axis: np.ndarray) -> np.ndarray:
    """Half the extent of a rectangle of size ``lw`` at ``yaw`` along unit ``axis``."""
    l, w = lw
    fx = np.abs(np.cos(yaw) * axis[:, 0] + np.sin(yaw) * axis[:, 1])
    fy = np.abs(-np.sin(yaw) * axis[:, 0] + np.cos(yaw) * axis[:, 1])
    return l / 2 * fx + w / 2 * fy
