"""The Gymnasium environment: API checkers, determinism, rewards, terrain consequences, life cycle."""

from __future__ import annotations

import dataclasses
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pybullet
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import terrain_gym  # noqa: F401  (registers the environments)
from terrain_gym.courses import Segment
from terrain_gym.envs import ENV_IDS, LEGACY_ENV_IDS, SPEED_ADAPT_ENV_ID
from terrain_gym.envs.costs import RewardWeights
from terrain_gym.envs.rollout import _has_time_limit, constant_speed, run_episode
from terrain_gym.envs.speed_adapt import OBS_MODES, REWARD_MODES, SpeedAdaptEnv
from terrain_gym.terrains import TERRAIN_NAMES

SHORT = [Segment("asphalt", 1.5), Segment("cobble", 1.5), Segment("mowed_grass", 1.5)]


class EnergyBelief:
    """A cheap, deterministic stand-in classifier: the belief follows the clip's loudness."""

    classes = TERRAIN_NAMES

    def __init__(self) -> None:
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, clip: np.ndarray) -> np.ndarray:
        level = float(np.sqrt(np.mean(np.square(clip, dtype=np.float64))))
        logits = -np.abs(np.log10(level + 1e-9) + np.linspace(0.5, 3.0, len(TERRAIN_NAMES)))
        p = np.exp(logits - logits.max())
        return p / p.sum()


def speed_action(v: float) -> np.ndarray:
    return np.array([2.0 * v / 1.2 - 1.0], dtype=np.float32)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("obs_mode", OBS_MODES)
def test_both_checkers_pass(env_id, obs_mode):
    _check_both(gym.make(env_id, obs_mode=obs_mode, belief_source=EnergyBelief(), course=SHORT))


def _check_both(env) -> None:
    try:
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)
    finally:
        env.close()


def test_registered_defaults_and_spaces():
    spec = gym.spec(ENV_IDS[0])
    assert spec.max_episode_steps == 1500 and isinstance(spec.entry_point, str)
    env = SpeedAdaptEnv(course=SHORT, belief_source="oracle")
    assert env.observation_space.shape == (9 + 5,)
    assert SpeedAdaptEnv(course=SHORT, obs_mode="blind", belief_source="oracle").observation_space.shape == (5,)
    audio = SpeedAdaptEnv(course=SHORT, obs_mode="audio", belief_source="oracle")
    assert audio.observation_space.shape == (3 * 7 * 32 + 5,)
    assert env.action_to_speed(np.array([-1.0])) == 0.0 and env.action_to_speed(np.array([1.0])) == 1.2
    assert env.action_to_speed(np.array([7.0])) == 1.2  # clipped to the Box, as documented


def _rollout(seed, n=12, **kw):
    env = SpeedAdaptEnv(course="random", return_audio=True, belief_source=EnergyBelief(), noise="aware", **kw)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(5)
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        out.append((obs, r, term, trunc, {k: v for k, v in info.items()}))
    env.close()
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b or (isinstance(a, float) and np.isnan(a) and np.isnan(b))


def test_same_seed_same_everything_other_seed_differs():
    a, b, c = _rollout(3), _rollout(3), _rollout(4)
    assert _same(a, b)
    assert all(len(step[4]["audio"]) == 8820 for step in a[1:])
    assert not np.array_equal(a[-1][4]["audio"], c[-1][4]["audio"])


@pytest.mark.parametrize("reward_mode", REWARD_MODES)
def test_reward_terms_follow_their_definitions(reward_mode):
    # Each term recomputed from the step's info: physics mode charges the measured vibration and
    # slip, belief mode the cost table's expected costs at the commanded speed weighted by the
    # belief, oracle mode the same weighted by the true terrain.
    env = SpeedAdaptEnv(course=SHORT, reward_mode=reward_mode, belief_source=EnergyBelief())
    _, info = env.reset(seed=0)
    w = env.weights
    limits = np.full(len(TERRAIN_NAMES), np.inf)
    for name, limit in w.speed_limits_mps:
        limits[TERRAIN_NAMES.index(name)] = limit
    progress, belief_differs = info["progress_m"], False
    for v in (1.2, 0.3, 0.9, 1.2, 0.1, 0.6):
        _, reward, _, _, info = env.step(speed_action(v))
        terms = info["reward_terms"]
        assert set(terms) == {"progress", "time", "vibration", "slip", "energy", "stuck", "zone"}
        assert reward == pytest.approx(sum(terms.values()), abs=1e-12)
        truth = info["terrain_index"]
        # The zone is the true terrain's, whatever the belief says (tested with a belief that is not the truth).
        zone = limits[truth] if truth >= 0 else np.inf
        assert info["speed_limit_mps"] == zone
        assert info["over_speed_limit"] == (info["speed_mps"] > zone)
        if reward_mode == "physics":
            vibration = max(0.0, info["vibration_mps2"] - w.vibration_limit_mps2)
            slip = info["slip_mps"]
            over = max(0.0, info["speed_mps"] - info["speed_limit_mps"])
        else:
            weights = info["belief"] if reward_mode == "belief" else np.eye(len(TERRAIN_NAMES))[truth]
            belief_differs |= not np.allclose(info["belief"], np.eye(len(TERRAIN_NAMES))[truth], atol=0.05)
            vib_k, slip_k = env.cost_table.expected(info["command_mps"])
            vibration = float(weights @ np.maximum(0.0, vib_k - w.vibration_limit_mps2))
            slip = float(weights @ slip_k)
            over = float(weights @ np.maximum(0.0, info["command_mps"] - limits))
        expected = {
            "progress": w.progress * (info["progress_m"] - progress),
            "time": -w.time * 0.2,
            "vibration": -w.vibration * vibration * 0.2,
            "slip": -w.slip * slip * 0.2,
            "energy": -w.energy * info["energy_j"],
            "stuck": -w.stuck if info["stuck"] else 0.0,
            "zone": -w.zone * over * 0.2,
        }
        assert terms == pytest.approx(expected, rel=1e-9, abs=1e-12)
        progress = info["progress_m"]
    if reward_mode != "physics":
        assert belief_differs  # the stand-in's beliefs are not the truth, so the modes differ
    env.close()


def heard_as_asphalt(clip: np.ndarray) -> np.ndarray:
    """A belief source that is always wrong on a floor: asphalt, an outdoor class without a zone."""
    return np.eye(len(TERRAIN_NAMES))[TERRAIN_NAMES.index("asphalt")]


@pytest.mark.parametrize("belief_source", ["oracle", heard_as_asphalt])
@pytest.mark.parametrize("reward_mode", REWARD_MODES)
def test_speed_zone_charges_speed_over_the_indoor_limit(reward_mode, belief_source):
    # The zone is the floor's, the one under the robot, whatever the belief says; the belief
    # only enters the zone term in belief mode (expected over the belief: none for asphalt).
    wrong = belief_source != "oracle"

    def zone_cost(env_id: str, speed: float) -> tuple[float, bool]:
        env = gym.make(env_id, course=[Segment("linoleum", 6.0)], course_seed=0, belief_source=belief_source,
                       reward_mode=reward_mode)
        env.reset(seed=0)
        costs, over = [], False
        for step in range(20):
            _, _, term, _, info = env.step(speed_action(speed))
            if step >= 5 and info["terrain"] == "linoleum":  # after the speed ramp, on the floor
                costs.append(-info["reward_terms"]["zone"])
                over |= info["over_speed_limit"]
                assert info["speed_limit_mps"] == (0.5 if env_id == ENV_IDS[0] else np.inf)
            if term:
                break
        env.close()
        return float(np.mean(costs)), over

    cost, over = zone_cost(ENV_IDS[0], 1.0)
    assert over
    if wrong and reward_mode == "belief":
        assert cost == 0.0  # the belief's zone: asphalt has none
    else:
        assert cost == pytest.approx(2.0 * 0.5 * 0.2, rel=0.1)  # zone weight x 0.5 m/s over x 200 ms
    assert zone_cost(ENV_IDS[0], 0.45) == (0.0, False)
    assert zone_cost(LEGACY_ENV_IDS[0], 1.0)[0] == 0.0  # -v0: physics costs only


def test_reward_weights_refuse_a_bad_speed_zone():
    with pytest.raises(ValueError, match=r"\(terrain, m/s\) pairs or a \{terrain: m/s\} mapping.*terrains: asphalt.*"
                                         r"got \('kitchen', 0.5\) in it"):
        RewardWeights(speed_limits_mps=(("kitchen", 0.5),))
    for bad in (5, [5], "wood"):  # a TypeError traceback, or "got 'w'", before 0.23.0
        with pytest.raises(ValueError, match=r"speed_limits_mps takes \(terrain, m/s\) pairs"):
            RewardWeights(speed_limits_mps=bad)
    for value in (-1.0, "fast", None, True, float("nan")):  # "fast" was "could not convert string to float"
        with pytest.raises(ValueError, match=r"the speed limit on wood must be a positive number of m/s"):
            RewardWeights(speed_limits_mps=(("wood", value),))
    assert np.isinf(RewardWeights().speed_limit_per_class()).sum() == 6
    # JSON's natural mapping works too, and the pairs come out as tuples of floats in the classes' order.
    assert RewardWeights(speed_limits_mps={"wood": 0.3, "carpet": 1}).speed_limits_mps == (("wood", 0.3), ("carpet", 1.0))
    assert RewardWeights(speed_limits_mps=[["carpet", 1], ["wood", 0.3]]) == RewardWeights(speed_limits_mps={"wood": 0.3, "carpet": 1})
    with pytest.raises(ValueError, match="gives wood twice"):
        RewardWeights(speed_limits_mps=[["wood", 0.3], ["wood", 0.5]])
    # ... and through the environment's weights= (what --env-kwargs gives), which had split a dict's keys.
    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv

    for given in ({"wood": 0.3}, [["wood", 0.3]]):
        env = SpeedAdaptEnv(belief_source="oracle", weights={"speed_limits_mps": given})
        assert env.weights.speed_limits_mps == (("wood", 0.3),)
        env.close()
    with pytest.raises(ValueError, match=r"speed_limits_mps takes \(terrain, m/s\) pairs"):
        SpeedAdaptEnv(belief_source="oracle", weights={"speed_limits_mps": 0.5})


def test_oracle_belief_equals_true_terrain():
    env = SpeedAdaptEnv(course=SHORT, course_seed=0, obs_mode="oracle", belief_source="oracle")
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, _, term, _, info = env.step(speed_action(0.6))
        truth = info["terrain_index"]
        assert truth >= 0 and info["belief"][truth] == 1.0 and info["belief_correct"]
        assert np.array_equal(obs[env.observation_layout["belief"]], np.eye(9)[truth])
        if term:
            break
    env.close()


def _vibration(terrain: str, speed: float) -> tuple[float, float]:
    env = SpeedAdaptEnv(course=[Segment(terrain, 8.0)], course_seed=1, belief_source="oracle")
    env.reset(seed=0)
    values = []
    for step in range(40):
        _, _, term, _, info = env.step(speed_action(speed))
        if step >= 8:  # after the speed ramp
            values.append((info["vibration_mps2"], -info["reward_terms"]["vibration"]))
        if term:
            break
    env.close()
    rms, cost = np.mean(values, axis=0)
    return float(rms), float(cost)


def test_fast_over_cobble_costs_more_vibration_than_slow():
    fast, slow = _vibration("cobble", 1.1), _vibration("cobble", 0.3)
    assert fast[0] > 2.0 * slow[0]
    assert fast[1] > slow[1] + 0.1


def _stuck_count(speed: float, seeds) -> int:
    stuck = 0
    for seed in seeds:
        env = SpeedAdaptEnv(course=[Segment("asphalt", 1.0), Segment("grass_medium_high", 10.0)],
                            course_seed=seed, belief_source="oracle")
        log = run_episode(env, constant_speed(speed), seed=0)
        stuck += log.stuck
        env.close()
    return stuck


def test_run_episode_stops_at_max_steps():
    # A bare SpeedAdaptEnv has no time limit: a crawling policy ran for ever before (MAX_EPISODE_STEPS now).
    env = SpeedAdaptEnv(course=SHORT, belief_source="oracle")
    log = run_episode(env, constant_speed(0.05), seed=0, max_steps=3)
    assert len(log.speed_mps) == 3 and log.truncated and not log.finished  # cut short, as a TimeLimit says
    made = gym.make(SPEED_ADAPT_ENV_ID, course=SHORT, belief_source="oracle")
    assert _has_time_limit(made) and not _has_time_limit(made.unwrapped)  # .unwrapped keeps spec, not the limit
    made.close()
    with pytest.raises(ValueError, match="max_steps must be a whole number of steps >= 1"):
        run_episode(env, constant_speed(0.05), seed=0, max_steps=0)
    env.close()


def test_fast_on_long_grass_gets_stuck_more_often_than_slow():
    # Of course seeds 0-7, 1.2 m/s got stuck on 2-5 and 0.4 m/s on none (session 23); the slow drives are the
    # costly ones (5 s each), so the test drives those four patches at both speeds.
    seeds = range(2, 6)
    assert _stuck_count(1.2, seeds) > _stuck_count(0.4, seeds)


def test_a_course_is_read_once_when_the_environment_is_made(tmp_path, monkeypatch):
    (tmp_path / "mine.json").write_text('[["cobble", 1.5]]')
    monkeypatch.chdir(tmp_path)
    env = SpeedAdaptEnv(course="mine.json", belief_source="oracle", course_seed=2)
    (tmp_path / "mine.json").write_text('[["carpet", 8.0]]')  # an edit after make changes nothing,
    monkeypatch.chdir(tmp_path.parent)  # nor does another working folder (this raised at reset)
    env.reset(seed=0)
    assert [p.terrain for p in env.course.patches] == ["cobble"] and env.course.name == "mine-s2"
    env.close()
    env = SpeedAdaptEnv(course=(s for s in [("wood", 1.5)]), belief_source="oracle")  # an iterator is kept
    env.reset(seed=0)
    assert [p.terrain for p in env.course.patches] == ["wood"]
    env.close()
    with pytest.raises(ValueError, match="course file 'nope.json' does not exist"):  # not "unknown course"
        SpeedAdaptEnv(course="nope.json", belief_source="oracle")


def test_a_copy_keeps_the_course_as_it_was_read(tmp_path):
    # A course file read at make: a deep copy or a pickle re-read it (an edit changed the copy's
    # course, a deleted file failed the copy). Segments given as an iterator: the copy and pickle
    # raised "cannot pickle 'generator' object", a wrapped env.spec was None with a warning, and
    # gym.make_vec's second environment found the iterator spent ("needs at least one segment").
    import copy

    (tmp_path / "mine.json").write_text('[["cobble", 1.5]]')
    env = SpeedAdaptEnv(course=str(tmp_path / "mine.json"), belief_source="oracle", course_seed=2)
    (tmp_path / "mine.json").write_text('[["carpet", 8.0]]')
    clone = copy.deepcopy(env)
    (tmp_path / "mine.json").unlink()
    for copied in (clone, pickle.loads(pickle.dumps(env))):
        copied.reset(seed=0)
        assert [p.terrain for p in copied.course.patches] == ["cobble"] and copied.course.name == "mine-s2"
        assert copied._init_args["course"] == str(tmp_path / "mine.json")  # the arguments as given
        copied.close()
    env.close()
    made = gym.make(ENV_IDS[0], course=(s for s in [("wood", 1.5)]), belief_source="oracle")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium's "An exception occurred ... while copying the environment spec"
        spec = made.spec
    assert spec is not None and spec.kwargs["course"] == (("wood", 1.5),)
    for copied in (copy.deepcopy(made), pickle.loads(pickle.dumps(made)), gym.make(spec)):
        copied.reset(seed=0)
        assert [p.terrain for p in copied.unwrapped.course.patches] == ["wood"]
        copied.close()
    made.close()
    with pytest.raises(ValueError, match="empty iterator.*give a list of segments"):  # was "needs at least one segment"
        gym.make_vec(ENV_IDS[0], num_envs=2, vectorization_mode="sync", course=iter([("wood", 1.5)]),
                     belief_source="oracle")


def test_bad_input_is_refused_clearly(tmp_path):
    env = SpeedAdaptEnv(course=SHORT, belief_source="oracle")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(speed_action(0.5))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], dtype=np.float32))
    with pytest.raises(ValueError, match="one number"):
        env.step(np.zeros(2, dtype=np.float32))
    for bad in (None, "0.5", [object()], True, np.array([True])):  # np.float64: None NaN, "0.5" 0.5, True 1
        with pytest.raises(ValueError, match=r"the action must be numbers .*got (NoneType|str|list|bool|ndarray)"):
            env.step(bad)
    torch = pytest.importorskip("torch")  # a policy's output still attached to its graph: the fix is named
    with pytest.raises(ValueError, match=r"cannot be read as numbers .*action.detach\(\).cpu\(\).numpy\(\)"):
        env.step(torch.tensor([0.2], requires_grad=True))

    class OnDevice:  # what a CUDA tensor does in np.asarray (this machine has none)
        def __array__(self, *args, **kwargs):
            raise TypeError("can't convert cuda:0 device type tensor to numpy")

    with pytest.raises(ValueError, match=r"cannot be read as numbers \(can't convert cuda:0.*\.cpu\(\)"):
        env.step(OnDevice())
    with pytest.raises(ValueError, match=r"takes no options, got \['course_seed'\].*gym.make"):
        env.reset(seed=0, options={"course_seed": 5})
    env.reset(seed=0, options={})  # what vector envs pass when there are none
    env.close()
    for kwargs, message in (
        ({"obs_mode": "pixels"}, "obs_mode 'pixels'; choose one of: belief, oracle, blind, audio"),
        ({"reward_mode": "fun"}, "reward_mode 'fun'; choose one of: physics, belief, oracle"),
        ({"noise": "rain"}, "noise 'rain'; choose one of: none, aware, white"),
        ({"noise": "street"}, "needs a finite snr_db"),
        ({"course": "moon"}, "unknown course 'moon'; choose 'random', one of: all_terrains"),
        ({"microphone": "lavalier"}, "choose one of: shotgun, phone, random"),
        ({"belief_source": 5}, "belief_source is 5; use 'clean', 'noise-aware', 'mic-robust', 'oracle'"),
        ({"belief_source": np.full(9, 1 / 9)}, "belief_source is a numpy array"),  # a belief, not a source of beliefs
    ):
        with pytest.raises(ValueError, match=message.replace("(", r"\(")):
            SpeedAdaptEnv(**{"belief_source": "oracle", **kwargs})
    with pytest.raises(FileNotFoundError, match="does not exist"):
        SpeedAdaptEnv(belief_source=str(tmp_path / "missing.pt"))


def test_random_microphone_is_drawn_per_episode_from_its_seed():
    def first_clip(env, seed):
        env.reset(seed=seed)
        return env.episode_microphone, env.step(speed_action(0.5))[4]["audio"]

    env = SpeedAdaptEnv(course=SHORT, belief_source="oracle", return_audio=True, microphone="random")
    mic_a, audio_a = first_clip(env, 3)
    mic_b, _ = first_clip(env, 4)
    again, audio_again = first_clip(env, 3)
    env.close()
    assert mic_a.name == "random" and mic_a != mic_b and again == mic_a and np.array_equal(audio_a, audio_again)
    shotgun = SpeedAdaptEnv(course=SHORT, belief_source="oracle", return_audio=True)
    mic_s, audio_s = first_clip(shotgun, 3)
    shotgun.close()
    assert mic_s.name == "shotgun" and not np.array_equal(audio_a, audio_s)
    # A microphone of one's own: every episode hears through it (this was refused as "unknown").
    mine = dataclasses.replace(mic_a, name="mine")
    own = SpeedAdaptEnv(course=SHORT, belief_source="oracle", return_audio=True, microphone=mine)
    mic_o, audio_o = first_clip(own, 3)
    own.close()
    assert mic_o is mine and np.array_equal(audio_o, audio_a)  # the same spec and seed: the same sound


def test_sample_bank_wheels_in_the_environment(tmp_path):
    # As generate --bank renders a dataset: a classifier trained on a bank's audio hears its wheels in closed loop.
    from terrain_gym.audio.bankgen import load_bank

    def first_clip(env):
        env.reset(seed=3)
        audio = env.step(speed_action(0.5))[4]["audio"]
        env.close()
        return audio

    banked = SpeedAdaptEnv(course=SHORT, belief_source="oracle", return_audio=True, bank="default")
    audio_bank = first_clip(banked)
    procedural = first_clip(SpeedAdaptEnv(course=SHORT, belief_source="oracle", return_audio=True))
    assert np.all(np.isfinite(audio_bank)) and np.abs(audio_bank).max() > 0 and not np.array_equal(audio_bank, procedural)
    bank = load_bank()
    as_object = SpeedAdaptEnv(course=SHORT, belief_source="oracle", return_audio=True, bank=bank)
    assert as_object.bank is bank and np.array_equal(first_clip(as_object), audio_bank)
    again = pickle.loads(pickle.dumps(banked))  # a vector env's worker gets the same wheels
    assert np.array_equal(first_clip(again), audio_bank)
    assert SpeedAdaptEnv(course=SHORT, bank="none").bank is None
    # A bank that lacks a terrain the course drives is refused when the environment is made.
    partial = type(bank)({t: list(bank.recordings(t)) for t in bank.terrains if t != SHORT[0].terrain})
    with pytest.raises(ValueError, match=f"no recordings of {SHORT[0].terrain}, which the course drives"):
        SpeedAdaptEnv(course=SHORT, bank=partial)
    with pytest.raises(ValueError, match="which random courses drive"):
        SpeedAdaptEnv(bank=partial)
    with pytest.raises(ValueError, match="bank must be a sample-bank folder, 'default' .* got int"):
        SpeedAdaptEnv(course=SHORT, bank=3)
    with pytest.raises(ValueError, match="does not exist"):
        SpeedAdaptEnv(course=SHORT, bank=str(tmp_path / "missing"))


def test_a_checkpoint_for_other_classes_is_refused(tmp_path):
    torch = pytest.importorskip("torch")
    from classifiers.checkpoint import CheckpointError, save_checkpoint
    from classifiers.dcnn import DCNN, DCNNConfig
    from classifiers.frontend import FrontEnd

    torch.manual_seed(0)
    fe = FrontEnd()
    fe.fit_mean([torch.randn(2, 8820) * 0.1])
    other = tuple(f"class_{i}" for i in range(9))
    save_checkpoint(tmp_path / "other.pt", DCNN(DCNNConfig.variant("m4")), fe, classes=other)
    with pytest.raises(CheckpointError, match="for classes"):
        SpeedAdaptEnv(belief_source=tmp_path / "other.pt")
    # A callable source's classes: another set, and one name as a string (read as six letters before).
    for classes, message in ((other, r"the belief source is for classes \('class_0'"),
                             ("cobble", "the belief source's classes is the string 'cobble'; give the tuple"),
                             (None, "the belief source's classes is None, not a sequence of class names")):
        source = type("Mine", (), {"classes": classes, "__call__": lambda self, clip: np.full(9, 1 / 9)})()
        with pytest.raises(ValueError, match=message):
            SpeedAdaptEnv(course=SHORT, belief_source=source)


def test_rgb_render_pickle_and_info():
    env = SpeedAdaptEnv(course=SHORT, belief_source="oracle", render_mode="rgb_array", return_audio=True)
    env.reset(seed=1)
    _, _, _, _, info = env.step(speed_action(0.5))
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 0
    assert info["audio"].shape == (8820,) and info["audio"].dtype == np.float32
    assert info["terrain_per_wheel"] == ("asphalt", "asphalt") and len(info["contact"]["normal_force_n"]) == 2
    clone = pickle.loads(pickle.dumps(env))
    obs, _ = clone.reset(seed=1)
    assert clone.observation_space.contains(obs)
    env.close()
    clone.close()
    made = gym.make(ENV_IDS[0], course=SHORT, belief_source="oracle")  # gym.make's spec survives a copy
    copied = pickle.loads(pickle.dumps(made))
    assert copied.spec == made.spec and copied.unwrapped.spec.id == ENV_IDS[0]
    made.close()
    copied.close()


def test_human_rendering_without_a_display_is_refused_not_a_hang(monkeypatch):
    # PyBullet's GUI connect prints "cannot connect to X server" and never returns.
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    with pytest.raises(RuntimeError, match="needs a display and DISPLAY is not set.*render_mode='rgb_array'"):
        SpeedAdaptEnv(course=SHORT, belief_source="oracle", render_mode="human")
    # DISPLAY set, but no X server there: PyBullet would end the whole Python process.
    import ctypes.util

    if ctypes.util.find_library("X11") is None:
        pytest.skip("libX11 is not installed: the display cannot be probed")
    monkeypatch.setenv("DISPLAY", ":97")
    with pytest.raises(RuntimeError, match=r"cannot connect to the X display DISPLAY=':97'.*xvfb-run"):
        SpeedAdaptEnv(course=SHORT, belief_source="oracle", render_mode="human")


def test_async_vector_env_under_fork_with_the_shipped_classifier(tmp_path):
    # Fork is AsyncVectorEnv's default on Linux: the parent's own environment (made to read the
    # spaces) must not leave torch's OpenMP pool behind, or each forked one hangs loading its
    # classifier. In a subprocess with a deadline, so that a regression fails instead of hanging.
    # Then a user's own torch belief source after multi-threaded torch work in the parent: the
    # forked environments run torch on one thread (an OpenMP pool does not survive a fork).
    script = textwrap.dedent("""
        import gymnasium as gym, numpy as np, torch, terrain_gym
        class Mine:
            classes = terrain_gym.TERRAIN_NAMES
            def reset(self):
                pass
            def __call__(self, clip):
                spectrum = torch.stft(torch.from_numpy(clip), 1024, 512, window=torch.hann_window(1024),
                                      return_complex=True).abs()
                return torch.softmax(spectrum.mean(-1)[:9], 0).double().numpy()
        def run(**kwargs):
            make = lambda: gym.make("TerrainGym/SpeedAdapt-v1", course=[("asphalt", 1.0)], **kwargs)
            envs = gym.vector.AsyncVectorEnv([make, make], context="fork")
            envs.reset(seed=0)
            _, rewards, *_ = envs.step(np.zeros((2, 1), np.float32))
            envs.close()
            return np.isfinite(rewards).all()
        shipped = run()
        torch.set_num_threads(2)
        torch.randn(256, 8820).exp().sum()  # starts the parent's OpenMP pool
        print("stepped", shipped, run(belief_source=Mine()))
    """)
    # From tmp_path: in a checkout, the working folder's terrain_gym/ would shadow the installed package.
    # Its own session, so that a hang's forked workers are killed with it.
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=tmp_path, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail("AsyncVectorEnv under fork hung (the forked environments never answered)")
    assert proc.returncode == 0, err[-2000:]
    assert "stepped True True" in out


def _connected_clients() -> int:
    return sum(pybullet.isConnected(i) for i in range(512))


def test_make_step_close_cycles_leak_nothing():
    before_clients = _connected_clients()
    before_fds = len(os.listdir("/proc/self/fd"))
    for i in range(100):
        env = gym.make(ENV_IDS[0], course=[Segment("asphalt", 0.8)], belief_source="oracle")
        env.reset(seed=i)
        env.step(env.action_space.sample())
        env.close()
    assert _connected_clients() == before_clients
    assert len(os.listdir("/proc/self/fd")) <= before_fds + 2


def _make(seed):
    def thunk():
        import terrain_gym  # noqa: F401

        return gym.make(ENV_IDS[0], course=SHORT, belief_source="oracle")
    return thunk


@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_async_vector_env(method):
    envs = gym.vector.AsyncVectorEnv([_make(0), _make(1)], context=method)
    try:
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (2, 14)
        obs, rewards, *_ = envs.step(np.zeros((2, 1), dtype=np.float32))
        assert np.all(np.isfinite(rewards))
    finally:
        envs.close()


@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_sb3_subproc_vec_env(method):
    from stable_baselines3.common.vec_env import SubprocVecEnv

    envs = SubprocVecEnv([_make(0), _make(1)], start_method=method)
    try:
        envs.seed(0)
        obs = envs.reset()
        assert obs.shape == (2, 14)
        obs, rewards, dones, infos = envs.step(np.zeros((2, 1), dtype=np.float32))
        assert np.all(np.isfinite(rewards)) and "reward_terms" in infos[0]
    finally:
        envs.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_checkers_pass_on_the_registered_defaults(env_id):
    _check_both(gym.make(env_id))  # the shipped clean DCNN-ST, the registered course


def test_shipped_classifier_beliefs_track_the_true_terrain():
    env = gym.make(ENV_IDS[1])  # campus, the shipped clean DCNN-ST, no noise
    log = run_episode(env, constant_speed(0.6), seed=0)
    env.close()
    on = log.terrain_index >= 0
    assert log.finished and on.mean() > 0.95
    assert log.belief_correct[on].mean() > 0.5


def test_ambient_noise_from_a_demand_folder(street_hum_demand):
    """A DEMAND folder replaces the stand-in of the category it holds: here STRAFFIC, a 300 Hz
    hum, dominates the clip at -10 dB; without the folder the street stand-in does not."""

    def hum_share(**kw) -> float:
        env = SpeedAdaptEnv(course=SHORT, belief_source=EnergyBelief(), noise="street", snr_db=-10.0,
                            return_audio=True, **kw)
        env.reset(seed=0)
        shares = []
        for _ in range(3):
            *_, info = env.step(np.array([0.0], np.float32))
            assert info["noise"] == "street"
            power = np.abs(np.fft.rfft(info["audio"].astype(np.float64))) ** 2
            f = np.fft.rfftfreq(len(info["audio"]), 1 / 44_100)
            shares.append(power[(f > 280) & (f < 320)].sum() / power.sum())
        env.close()
        return float(np.mean(shares))

    assert hum_share(demand=street_hum_demand) > 0.5
    assert hum_share() < 0.2
    # Environments made in one process (evaluate-agent's conditions) read the folder once.
    first, second = (SpeedAdaptEnv(course=SHORT, belief_source="oracle", noise="street", snr_db=0.0,
                                   demand=street_hum_demand) for _ in range(2))
    assert first._noise_bank.recordings("street")[0] is second._noise_bank.recordings("street")[0]
    with pytest.raises(ValueError, match="demand= gives the ambient noise"):
        SpeedAdaptEnv(course=SHORT, belief_source="oracle", demand=street_hum_demand)
    with pytest.raises(ValueError, match="no DEMAND recordings"):
        SpeedAdaptEnv(course=SHORT, belief_source="oracle", noise="aware", demand=street_hum_demand / "STRAFFIC")


def test_a_demand_folder_without_the_noise_category_is_refused(street_hum_demand):
    """Its stand-in was mixed silently, where audio and generate refuse such a folder."""
    with pytest.raises(ValueError, match=r"^demand=.*demand\w* holds no domestic recording \(DKITCHEN, DLIVING, DWASHING\), "
                                         r"so its noise would be the synthetic stand-in; add one, or drop demand="):
        SpeedAdaptEnv(course=SHORT, belief_source="oracle", noise="domestic", snr_db=0.0, demand=street_hum_demand)
    SpeedAdaptEnv(course=SHORT, belief_source="oracle", noise="white", snr_db=0.0, demand=street_hum_demand).close()
    aware = SpeedAdaptEnv(course=SHORT, belief_source="oracle", noise="aware", demand=street_hum_demand)
    assert aware._noise_bank.sources["street"] == "demand" and aware._noise_bank.sources["domestic"] == "synthetic"
    aware.close()


def test_a_bad_belief_ends_the_episode_until_reset():
    class Flaky(EnergyBelief):
        bad = False
        broken = False

        def __call__(self, clip):
            if self.broken:
                return 1 / 0
            return np.full(len(TERRAIN_NAMES), np.nan) if self.bad else super().__call__(clip)

    source = Flaky()
    env = SpeedAdaptEnv(course=SHORT, belief_source=source)
    env.reset(seed=0)
    env.step(speed_action(0.6))
    source.bad = True
    with pytest.raises(ValueError, match="belief_source .* returned a bad belief: a belief must be finite.*call reset"):
        env.step(speed_action(0.6))
    source.bad = False
    # The failed step had run its physics: the episode is half-stepped, so it refuses to go on.
    with pytest.raises(RuntimeError, match="the last step failed halfway .*call reset"):
        env.step(speed_action(0.6))
    env.reset(seed=0)
    _, _, _, _, info = env.step(speed_action(0.6))
    assert info["reward_terms"]["progress"] < 0.3  # one 200 ms step's worth, not the lost steps'
    source.broken = True  # a source that fails is named too, its own error chained
    with pytest.raises(RuntimeError, match="belief_source .* raised ZeroDivisionError: division by zero; call reset") as err:
        env.step(speed_action(0.6))
    assert isinstance(err.value.__cause__, ZeroDivisionError)
    with pytest.raises(RuntimeError, match="the last step failed halfway"):
        env.step(speed_action(0.6))
    env.close()
    with pytest.raises(ValueError, match=r"n_audio_clips must be a whole number of clips in \[1, 50\]"):
        SpeedAdaptEnv(obs_mode="audio", n_audio_clips=0, belief_source="oracle")


def test_a_belief_that_is_no_array_or_a_failing_reset_stops_the_episode_by_name():
    import torch

    class Source(EnergyBelief):
        give = "ok"
        fail_reset = False

        def __call__(self, clip):
            clip /= max(float(np.abs(clip).max()), 1e-9)  # normalised in place: the env's clip is a copy
            belief = super().__call__(clip)
            if self.give == "grad":  # a tensor still attached to its graph: np.asarray refuses it
                return torch.tensor(belief, requires_grad=True)
            return {"asphalt": 1.0} if self.give == "dict" else belief[None] if self.give == "batch" else belief

        def reset(self):
            if self.fail_reset:
                raise OSError("model server gone")
            super().reset()

    source = Source()
    env = SpeedAdaptEnv(course=SHORT, belief_source=source, return_audio=True)
    env.reset(seed=0)
    info = env.step(speed_action(0.6))[4]
    assert float(np.abs(info["audio"]).max()) < 0.99  # not the source's normalised copy
    for give, message in (("grad", r"got Tensor .*torch.no_grad\(\)"), ("dict", r"got dict"),
                          ("batch", r"got \(1, 9\) \(a batch of one, as predict_proba gives: return belief\[0\]\)")):
        source.give = give
        with pytest.raises(ValueError, match=rf"returned a bad belief: a belief must .*{message}"):
            env.step(speed_action(0.6))
        source.give = "ok"
        with pytest.raises(RuntimeError, match="the last step failed halfway"):  # not stepped on
            env.step(speed_action(0.6))
        env.reset(seed=0)
    source.fail_reset = True
    with pytest.raises(RuntimeError, match=r"its reset\(\) raised OSError: model server gone; the episode cannot start"):
        env.reset(seed=0)
    with pytest.raises(RuntimeError, match=r"the last reset\(\) failed halfway .*call reset\(\) before step"):
        env.step(speed_action(0.6))
    source.fail_reset = False
    env.reset(seed=0)
    assert env.step(speed_action(0.6))[4]["reward_terms"]["progress"] < 0.3  # one step's worth
    env.close()

    class NoReset(EnergyBelief):
        reset = None

    with pytest.raises(ValueError, match="the belief source's reset is None, not a method"):
        SpeedAdaptEnv(course=SHORT, belief_source=NoReset())


def test_a_tied_belief_is_not_correct():
    from terrain_gym.beliefs import belief_correct

    uniform = np.full(len(TERRAIN_NAMES), 1.0 / len(TERRAIN_NAMES))
    assert not belief_correct(uniform, 0)  # argmax would credit it to asphalt
    sure = np.eye(len(TERRAIN_NAMES))[[0, 3, 3]]
    assert belief_correct(sure, np.array([0, 3, 2])).tolist() == [True, True, False]
    assert belief_correct(sure, np.array([-1, -1, -1])).tolist() == [False] * 3  # off course: never correct
    env = SpeedAdaptEnv(course=SHORT, belief_source=lambda clip: uniform)
    env.reset(seed=0)
    assert env.step(speed_action(0.6))[4]["belief_correct"] is False
    env.close()


def test_a_bad_course_is_refused_when_the_environment_is_made(tmp_path):
    unknown = tmp_path / "unknown.json"
    unknown.write_text('[["lava", 3.0]]')
    for course, message in (([("lava", 3.0)], "unknown terrain 'lava'"), ([("asphalt", 0.01)], "segment 0"),
                            ([], "at least one segment"), (str(unknown), "unknown terrain 'lava'")):
        with pytest.raises(ValueError, match=message):  # at gym.make, not at the first reset (or in a worker)
            gym.make("TerrainGym/SpeedAdapt-v1", course=course, belief_source="oracle")
    with pytest.raises(ValueError, match=r"course_width_m \(record's --course-width.*\[0.8, 20\].*got 0.5"):
        gym.make("TerrainGym/SpeedAdapt-v1", course="campus", course_width_m=0.5, belief_source="oracle")
    # A course file is read as JSON whatever its suffix.
    plain = tmp_path / "course.txt"
    plain.write_text('[["asphalt", 1.5], ["cobble", 1.5]]')
    env = gym.make("TerrainGym/SpeedAdapt-v1", course=str(plain), belief_source="oracle")
    env.reset(seed=0)
    assert env.unwrapped.course.name.startswith("course-s")
    env.close()


def test_course_width_reaches_the_course_and_the_ground():
    for width, on_course in ((1.6, False), (3.0, True)):
        env = gym.make("TerrainGym/SpeedAdapt-v1", course=[("asphalt", 2.0)], course_width_m=width, belief_source="oracle")
        env.reset(seed=0)
        course = env.unwrapped.course
        # A point 1.2 m to the side of the start: off a 1.6 m course, on a 3 m one.
        start = np.asarray(course.polyline.point_at(0.5))
        assert course.width_m == width and (course.patch_at(start[None] + [[0.0, 1.2]])[0] >= 0) == on_course
        env.close()


def test_stepping_an_ended_episode_is_refused_until_reset():
    env = SpeedAdaptEnv(course=[Segment("asphalt", 1.0)], belief_source="oracle")
    env.reset(seed=0)
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(speed_action(1.2))
    assert info["finished"]
    with pytest.raises(RuntimeError, match=r"the episode has ended \(finished: terminated=True\); call reset\(\)"):
        env.step(speed_action(1.2))  # it drove on past the course's end (and repeated a stuck penalty)
    env.reset(seed=0)
    env.step(speed_action(1.2))
    env.close()


def test_a_half_precision_belief_is_renormalised_and_scores_are_refused():
    torch = pytest.importorskip("torch")
    scores = torch.randn(9, generator=torch.Generator().manual_seed(0)) * 3
    half = torch.softmax(scores, 0).to(torch.bfloat16).float().numpy()
    env = SpeedAdaptEnv(course=SHORT, belief_source=lambda clip: half)
    env.reset(seed=0)
    belief = env.step(speed_action(0.6))[4]["belief"]
    assert abs(half.sum() - 1) > 1e-6 and belief.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(belief, half / half.sum())
    env = SpeedAdaptEnv(course=SHORT, belief_source=lambda clip: scores.numpy())
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"(?s)sum to 1 \(within 0.01\), got .* \(sum -6.97138\); apply a softmax"):
        env.step(speed_action(0.6))


def test_beliefs_numpy_would_misread_are_refused_by_what_they_are():
    from terrain_gym.beliefs import check_belief

    torch = pytest.importorskip("torch")
    uniform = np.full(9, 1 / 9)
    with pytest.raises(ValueError, match=r"got NoneType None; does the source's __call__ return its belief\?"):
        check_belief(None)  # a missing return: 0.21.0 said "shape (9,), got ()"
    with pytest.raises(ValueError, match=r"got float 1.0$"):
        check_belief(1.0)
    with pytest.raises(ValueError, match="got a complex array"):  # numpy dropped the imaginary part
        check_belief(uniform + 0.1j)
    with pytest.raises(ValueError, match="got a masked array"):  # numpy read the masked entry's raw value
        check_belief(np.ma.masked_array(uniform, mask=[True] + [False] * 8))
    with pytest.raises(ValueError, match=r"\.float\(\)\.cpu\(\)\.numpy\(\), which also reads bfloat16"):
        check_belief(torch.full((9,), 1 / 9, dtype=torch.bfloat16))  # .cpu().numpy() alone fails on bfloat16
    with pytest.raises(ValueError, match=r"must be finite, got \[ *nan .*\]: the classifier produced NaN"):
        check_belief(np.r_[np.nan, uniform[1:]])  # not "apply a softmax", which cannot mend NaN
    rounded = np.r_[-1e-10, 2 / 9 + 1e-10, uniform[2:]]  # sums to 1, a hair below zero
    assert check_belief(rounded).min() == 0.0 and check_belief(rounded).sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(check_belief(uniform.astype(np.float32)), uniform.astype(np.float32))  # unchanged


def test_one_stateful_source_in_two_open_environments_is_warned():
    class Stateful:
        def reset(self):
            pass

        def __call__(self, clip):
            return np.full(9, 1 / 9)

    source = Stateful()
    first = SpeedAdaptEnv(course=SHORT, belief_source=source)
    with pytest.warns(UserWarning, match=r"one belief source object \(Stateful\) now serves 2 open environments"):
        second = SpeedAdaptEnv(course=SHORT, belief_source=source)
    second.close()
    first.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = SpeedAdaptEnv(course=SHORT, belief_source=source)  # the others closed: no warning
        plain = [SpeedAdaptEnv(course=SHORT, belief_source=lambda clip: np.full(9, 1 / 9)) for _ in range(2)]
    for env in (again, *plain):  # a function without reset() holds no state to share
        env.close()


def test_speed_to_action_inverts_action_to_speed_at_any_top_speed():
    from terrain_gym.envs.speed_adapt import SpeedAdaptEnv, speed_to_action

    np.testing.assert_array_equal(speed_to_action(0.7), speed_action(0.7))  # the documented mapping
    for top in (1.2, 2.0):
        env = SpeedAdaptEnv(belief_source="oracle", sim_config={"max_speed_mps": top})
        try:
            assert env.max_speed_mps == top
            for v in (0.0, 0.35, 0.9, top):
                assert env.action_to_speed(speed_to_action(v, env.max_speed_mps)) == pytest.approx(v, abs=1e-6)
        finally:
            env.close()


def test_the_clips_are_one_continuous_recording():
    # Each step's clip continues the last one: the renderer's delays, filters and controls carry
    # over, so the clips joined are the episode's trace rendered in one piece (the first clip
    # front-padded to 200 ms, as the environment does).
    import copy

    from terrain_gym.trace import ContactTrace

    env = SpeedAdaptEnv(course=SHORT, belief_source="oracle", microphone="shotgun", return_audio=True)
    env.reset(seed=0)
    fresh = copy.deepcopy(env._renderer)  # as reset left it
    traces, sizes = [], []
    render = env._renderer.render_capsule

    def spy(trace):
        out = render(trace)
        traces.append(trace)
        sizes.append(out.size)
        return out

    env._renderer.render_capsule = spy
    clips = [env.step(speed_action(v))[4]["audio"] for v in (0.6, 0.9, 1.2, 0.3, 0.8, 1.0)]
    env.close()
    n = clips[0].size
    assert sizes[1:] == [n] * (len(clips) - 1)  # only the first clip is short of 200 ms
    capsule = fresh.render_capsule(ContactTrace.concatenate(traces))
    assert capsule.size == sum(sizes)
    first = np.pad(capsule[: sizes[0]], (n - sizes[0], 0))[-n:]
    expected = fresh.microphone(np.concatenate([first, capsule[sizes[0]:]])).astype(np.float32)
    np.testing.assert_array_equal(np.concatenate(clips), expected)


def test_speed_bounds_cover_a_faster_sim_config():
    # A sim_config faster than 1.2 m/s had its measured speed clipped at the fixed 2 m/s bound.
    env = gym.make("TerrainGym/SpeedAdaptCampus-v1", belief_source="oracle")
    sl = env.unwrapped.observation_layout["speed_mps"]
    assert (env.observation_space.low[sl][0], env.observation_space.high[sl][0]) == (-2.0, 2.0)  # default unchanged
    env.close()
    env = gym.make("TerrainGym/SpeedAdaptCampus-v1", belief_source="oracle",
                   sim_config={"max_speed_mps": 3.0, "max_wheel_torque_nm": 8.0})
    assert env.observation_space.high[sl][0] == pytest.approx(5.0)
    env.reset(seed=0)
    fastest = 0.0
    for _ in range(8):
        obs, _, terminated, _, info = env.step(np.ones(1, np.float32))
        assert obs in env.observation_space
        assert obs[sl][0] == np.float32(info["speed_mps"])  # the measured speed, not the bound
        fastest = max(fastest, info["speed_mps"])
        if terminated:
            break
    assert fastest > 2.0
    env.close()
