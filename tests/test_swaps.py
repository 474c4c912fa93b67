"""Suspected module swaps from a few steps of walking (``fusion.swaps``), on the synthetic
lab's walks (both sensor profiles, three seeds) and through the live check of a real server
whose emulated suit has two modules strapped to the wrong legs.

Tried: correct placement walking (no suspect), standing (no judgement), a left/right exchange
of shanks, of feet, of a shank and the other foot, thigh↔shank on one leg.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _server import ServerProcess, live_check_until

from fusion import synthetic
from fusion.recording import Recording
from fusion.swaps import suspected_swaps

RATE = 200.0


def _gyro(seed: int, profile: str, t0: float, t1: float) -> dict[str, np.ndarray]:
    rec = synthetic.walk(seed=seed, profile=profile).recording
    t = rec.modules["pelvis"].time_s
    keep = (t >= t0) & (t < t1)
    out = {}
    for seg, sig in rec.modules.items():
        g = sig.gyro_rates()
        assert g is not None
        out[seg] = g[keep]
    return out


@pytest.mark.parametrize("profile", ["clean", "paper_hardware"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_correct_placement_is_not_suspected_and_standing_is_not_judged(seed: int,
                                                                       profile: str) -> None:
    walking = suspected_swaps(_gyro(seed, profile, 4.0, 6.0), RATE)  # two seconds, ~2 steps
    assert walking.walking and walking.suspects == []
    for seg, (own, across) in walking.side_correlation.items():
        assert own > 0.8 and across < -0.5, seg
    standing = suspected_swaps(_gyro(seed, profile, 0.0, 2.5), RATE)
    assert not standing.walking and standing.suspects == []


@pytest.mark.parametrize("a, b, words", [
    ("left_shank", "right_shank", "swings with"),
    ("left_foot", "right_foot", "swings with"),
    ("left_shank", "right_foot", "swings with"),
    ("left_thigh", "left_shank", "thigh and shank modules swapped"),
    ("right_thigh", "right_shank", "thigh and shank modules swapped"),
])
@pytest.mark.parametrize("profile", ["clean", "paper_hardware"])
def test_a_swap_is_suspected(a: str, b: str, words: str, profile: str) -> None:
    g = _gyro(1, profile, 4.0, 6.0)
    g[a], g[b] = g[b], g[a]
    result = suspected_swaps(g, RATE)
    assert len(result.suspects) == 1 and words in result.suspects[0], result.suspects


def _swapped(a: str, b: str) -> Recording:
    rec = synthetic.walk(seed=0, profile="clean").recording
    mods = dict(rec.modules)
    mods[a] = replace(rec.modules[b], module=rec.modules[a].module, segment=a)
    mods[b] = replace(rec.modules[a], module=rec.modules[b].module, segment=b)
    return replace(rec, modules=mods)


def test_the_live_check_names_a_swap_once_the_subject_walks(tmp_path: Path) -> None:
    from hardware.emulator import Emulator

    emu = Emulator(mode="at", recording=_swapped("left_shank", "right_shank"),
                   link=tmp_path / "swapped.tty", register=False)

    def suspected(check: dict) -> bool:
        swaps = check.get("swaps")
        return bool(swaps and swaps["walking"] and swaps["suspects"])

    # a walk loop of the emulated subject is ≈ 12 s; a loaded machine's server may need
    # several to judge one walking stretch
    check = live_check_until(tmp_path / "data", emu, suspected, 120)
    # the same check lists it among its problems and is not ready (the next check may
    # already see the emulated subject standing, and then it does not judge)
    assert any("swapped" in p for p in check["problems"]) and not check["ready"]


def test_the_live_check_of_a_correct_suit_suspects_nothing(tmp_path: Path) -> None:
    with ServerProcess(tmp_path / "data", args=["--emulator"]) as srv, srv.client() as c:
        assert c.post("/api/live/start", json={}).status_code == 201
        judged = 0
        deadline = time.monotonic() + 15  # more than one loop of the emulated walk
        while time.monotonic() < deadline:
            time.sleep(0.5)
            swaps = c.get("/api/live/check").json().get("swaps")
            if swaps and swaps["walking"]:
                judged += 1
                assert swaps["suspects"] == [], swaps
        c.post("/api/live/stop")
    assert judged >= 3, "the check never saw walking"
