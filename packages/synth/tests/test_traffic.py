"""Traffic like KITTI's: over a handful of drives, every behaviour that makes moving vs static hard shows up."""

from __future__ import annotations

import numpy as np
import pytest

from bevmod_synth.motion import Profile
from bevmod_synth.scene import build_scene


@pytest.fixture(scope="module")
def scenes():
    return [build_scene(seed, 1, 80) for seed in range(8)]


def test_behaviours_across_drives(scenes):
    seen = set()
    for scene in scenes:
        for agent, track in zip(scene.traffic.agents, scene.tracks, strict=True):
            kind = agent.model.object_type
            if agent.behaviour == "driving" and kind != "Cyclist":
                standing = track.speed == 0
                if standing.all():
                    seen.add("vehicle standing in a lane")
                elif standing.any():
                    seen.add("vehicle stopping or starting in a lane")
                else:
                    seen.add("vehicle driving")
                yaw_to_road = np.cos(
                    track.yaw[0] - scene.road.pose(scene.road.to_road(track.x[:1], track.y[:1])[0])[2][0]
                )
                seen.add("with the ego's direction" if yaw_to_road > 0 else "against the ego's direction")
            elif agent.behaviour == "driving":
                seen.add("slow cyclist" if track.speed.max() < 7 else "cyclist")
            else:
                seen.add(f"{kind} {agent.behaviour}")
        ego_speed = scene.traffic.ego.speed(scene.times)
        if (ego_speed == 0).any():
            seen.add("ego stops")
        if ego_speed.max() > 8:
            seen.add("ego drives")
        if np.ptp(scene.ego.attitude(scene.times)[2]) > np.deg2rad(5):
            seen.add("ego turns")
    expected = {
        "vehicle standing in a lane",
        "vehicle stopping or starting in a lane",
        "vehicle driving",
        "with the ego's direction",
        "against the ego's direction",
        "slow cyclist",
        "Car parked",
        "Pedestrian walking",
        "Pedestrian standing",
        "Pedestrian crossing",
        "ego stops",
        "ego drives",
        "ego turns",
    }
    assert expected <= seen, expected - seen


def test_parked_and_moving_vehicles_share_one_appearance_distribution(scenes):
    parked, moving = [], []
    for scene in scenes:
        for agent in scene.traffic.agents:
            if agent.model.object_type == "Car":
                (parked if agent.behaviour == "parked" else moving).append(agent.model.size_lwh)
    parked, moving = np.array(parked), np.array(moving)
    assert len(parked) > 20 and len(moving) > 20
    np.testing.assert_allclose(parked.mean(axis=0), moving.mean(axis=0), rtol=0.05)


def test_a_profile_stops_exactly():
    profile = Profile.drive(10.0, [(1.0, 0.0, 2.5), (8.0, 6.0, 1.5)], -5.0, 20.0)
    assert profile.speed(0.5) == 10.0 and profile.speed(6.0) == 0.0
    assert profile.distance(5.0) == profile.distance(7.9)
    assert profile.speed(12.0) == 6.0
    assert profile.distance(1.0) - profile.distance(0.0) == pytest.approx(10.0)
