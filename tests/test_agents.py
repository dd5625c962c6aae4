"""Agents: baselines through evaluate-agent, deterministic evaluation, a tiny PPO run, the demo."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.evaluate import condition_grid, evaluate_agent, select_conditions
from agents.policies import BASELINES, best_blind_speed, load_policy, target_speeds
from terrain_gym.cli import main
from terrain_gym.envs.costs import PHYSICS_ONLY_WEIGHTS, CostTable
from terrain_gym.envs.rollout import run_episode
from terrain_gym.envs.speed_adapt import SpeedAdaptEnv
from terrain_gym.terrains import TERRAIN_NAMES


@pytest.fixture
def short_course(tmp_path):
    path = tmp_path / "short.json"
    path.write_text(json.dumps([["asphalt", 2.0], ["cobble", 2.0], ["grass_medium_high", 2.0]]))
    return str(path)


def test_condition_grid_covers_the_issue():
    full = condition_grid("full")
    assert len(full) == 3 * (1 + 7 * 4 + 1)
    assert {c.microphone for c in full} == {"shotgun", "phone"}
    assert {c.classifier for c in full} == {"clean", "noise-aware", "mic-robust"}
    with pytest.raises(ValueError, match="choose full, quick or clean"):
        condition_grid("huge")


def test_conditions_select_part_of_a_grid(short_course):
    names = ["noise-aware/street@0dB", "clean/clean"]
    assert [c.name for c in select_conditions("quick", names)] == ["clean/clean", "noise-aware/street@0dB"]
    with pytest.raises(ValueError, match="unknown condition.*choose from: clean/clean"):
        select_conditions("quick", ["clean/street@5dB"])
    # One string is the comma-separated list --conditions takes, not its characters.
    assert [c.name for c in select_conditions("quick", "clean/clean, noise-aware/street@0dB")] == \
        ["clean/clean", "noise-aware/street@0dB"]
    result, _ = evaluate_agent("slow", episodes=1, grid="quick", course=short_course, conditions=["clean/street@0dB"])
    assert list(result["conditions"]) == ["clean/street@0dB"]
    assert result["mean_return_condition"] == "clean/street@0dB"
    assert result["mean_return"] == result["conditions"]["clean/street@0dB"]["return"]


def test_evaluate_agent_mixes_a_demand_folder_into_the_noisy_conditions(short_course, street_hum_demand, tmp_path):
    names = ["clean/clean", "clean/street@0dB"]
    result, _ = evaluate_agent("slow", episodes=1, grid="quick", course=short_course, conditions=names,
                               demand=street_hum_demand)
    assert result["demand"] == str(street_hum_demand) and list(result["conditions"]) == names
    assert result["noise_sources"] == {"street": "demand"}
    # A category the folder lacks (the environment refuses such a folder) keeps its stand-in, and says so.
    lacking = ["clean/domestic@0dB"]
    with pytest.warns(UserWarning, match=r"DEMAND folder .* holds no recording of domestic: the conditions of it "
                                         r"mix the synthetic stand-in \(noise_sources"):
        result, _ = evaluate_agent("slow", episodes=1, grid="full", course=short_course, conditions=lacking,
                                   demand=street_hum_demand)
    assert result["noise_sources"] == {"domestic": "synthetic"}
    plain, _ = evaluate_agent("slow", episodes=1, grid="full", course=short_course, conditions=lacking)
    assert result["conditions"] == plain["conditions"]  # the stand-in it had before
    # A folder that no selected condition uses is said to go unused (0.28.0; it was ignored silently).
    with pytest.warns(UserWarning, match=r"--demand .* is not used: no condition selected mixes noise \(grid quick, "
                                         r"--conditions\); select noisy conditions, or drop --demand"):
        evaluate_agent("slow", episodes=1, grid="quick", course=short_course, conditions=["clean/clean"],
                       demand=street_hum_demand)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no DEMAND recordings"):
        evaluate_agent("slow", episodes=1, grid="quick", course=short_course, conditions=names,
                       demand=tmp_path / "empty")


def test_rules_follow_the_cost_table_and_the_speed_zones():
    table = CostTable.load()
    policy, _ = load_policy("oracle_rule", table)
    k = int(np.argmin(table.safe_speed_mps))
    action = policy(np.zeros(14), {"terrain_index": k})
    assert (action[0] + 1) / 2 * 1.2 == pytest.approx(table.safe_speed_mps[k], abs=1e-6)
    # Linoleum is safe at 1.0 m/s for vibration, but it is an indoor floor: the zone caps it.
    lino = TERRAIN_NAMES.index("linoleum")
    assert table.safe_speed_mps[lino] > 0.5
    action = policy(np.zeros(14), {"terrain_index": lino})
    assert (action[0] + 1) / 2 * 1.2 == pytest.approx(0.5, abs=1e-6)
    physics_only, _ = load_policy("oracle_rule", table, PHYSICS_ONLY_WEIGHTS)
    action = physics_only(np.zeros(14), {"terrain_index": lino})
    assert (action[0] + 1) / 2 * 1.2 == pytest.approx(table.safe_speed_mps[lino], abs=1e-6)
    belief = np.full(9, 1 / 9)
    action = load_policy("belief_rule", table)[0](np.zeros(14), {"belief": belief})
    assert (action[0] + 1) / 2 * 1.2 == pytest.approx(target_speeds(table).mean(), abs=1e-6)
    assert table.speeds_mps[0] <= best_blind_speed(table) <= table.speeds_mps[-1]
    # Zones make every fast speed dearer, so the best blind speed does not rise.
    assert best_blind_speed(table) <= best_blind_speed(table, PHYSICS_ONLY_WEIGHTS)
    with pytest.raises(ValueError, match="unknown policy 'zoom'"):
        load_policy("zoom")


@pytest.mark.parametrize("baseline", BASELINES)
def test_each_baseline_runs_through_evaluate_agent(baseline, short_course, tmp_path):
    out = tmp_path / baseline
    code = main(["evaluate-agent", "--policy", baseline, "--episodes", "1", "--grid", "clean", "--course",
                 short_course, "--json", str(out / "eval.json"), "--figures", str(out), "--quiet"])
    assert code == 0
    result = json.loads((out / "eval.json").read_text())
    row = result["conditions"]["clean/clean"]
    for key in ("return", "completion_time_s", "mean_speed_mps", "vibration_over_limit", "over_speed_limit",
                "mean_slip_mps", "stuck", "belief_accuracy"):
        assert key in row
    assert result["mean_return"] == row["return"]
    for name in ("trajectory.png", "belief_timeline.png", "robustness.png"):
        assert (out / name).stat().st_size > 1000


def test_robustness_figure_draws_every_shipped_classifier(tmp_path):
    from agents.evaluate import CLASSIFIERS, robustness_figure

    row = {"return": 1.0, "belief_accuracy": 0.9}
    conditions = {f"{clf}/{what}": row for clf in CLASSIFIERS
                  for what in ("clean", "street@0dB", "street@-10dB", "clean/phone")}
    drawn = robustness_figure({"policy": "ppo", "episodes": 2, "conditions": conditions}, tmp_path / "r.png")
    assert drawn == {"curves": len(CLASSIFIERS), "phone": len(CLASSIFIERS)} and len(CLASSIFIERS) == 3
    none = robustness_figure({"policy": "ppo", "conditions": {"mic-robust/clean": row}}, tmp_path / "none.png")
    assert none == {"curves": 0, "phone": 0}
    assert (tmp_path / "r.png").stat().st_size > 1000 and (tmp_path / "none.png").is_file()


def test_evaluation_is_deterministic(short_course):
    a, _ = evaluate_agent("belief_rule", episodes=1, grid="clean", course=short_course, seed=7)
    b, _ = evaluate_agent("belief_rule", episodes=1, grid="clean", course=short_course, seed=7)
    assert a == b


def test_an_interrupted_evaluation_goes_on_where_it_stopped(short_course, tmp_path, capsys, monkeypatch):
    # The full grid is 450 episodes (about 3 hours): a Ctrl-C had lost them all.
    from agents.commands import progress_path
    from terrain_gym.cli import main

    names = ["clean/clean", "clean/street@0dB", "noise-aware/clean"]
    kw = dict(episodes=1, grid="quick", course=short_course, conditions=names, seed=3)
    whole, whole_logs = evaluate_agent("slow", **kw)
    progress = tmp_path / "eval.progress.json"
    ran = []

    def stop_in_the_second():
        ran.append(1)
        if len(ran) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        evaluate_agent("slow", **kw, progress=progress, on_episode=stop_in_the_second)
    assert list(json.loads(progress.read_text())["conditions"]) == ["clean/clean"]  # the finished one kept
    ran.clear()
    resumed, logs = evaluate_agent("slow", **kw, progress=progress, on_episode=lambda: ran.append(1))
    assert len(ran) == 3  # the bar still counts every episode; two were driven
    assert {k: v for k, v in resumed.items() if k != "machine"} == {k: v for k, v in whole.items() if k != "machine"}
    assert np.array_equal(logs["clean/clean"].reward, whole_logs["clean/clean"].reward)  # the figures' episode, again
    # Another evaluation's file is refused, naming what differs; a damaged one too.
    with pytest.raises(ValueError, match=r"holds the progress of another evaluation \(episodes, seed differ\)"):
        evaluate_agent("slow", **{**kw, "episodes": 2, "seed": 4}, progress=progress)
    (tmp_path / "bad.progress.json").write_text("{")
    with pytest.raises(ValueError, match="is not a readable evaluate-agent progress file"):
        evaluate_agent("slow", **kw, progress=tmp_path / "bad.progress.json")
    # Runs over parts of the grid add to one file: its key names the grid's classifiers, not the part's.
    part = tmp_path / "part.progress.json"
    evaluate_agent("slow", **{**kw, "conditions": ["clean/clean"]}, progress=part)
    joined, _ = evaluate_agent("slow", **kw, progress=part)
    assert joined["conditions"] == whole["conditions"]
    # The command keeps it beside --json (or in --figures) and removes it once the outputs are written.
    assert progress_path("r/e.json", "f") == Path("r/e.progress.json") and progress_path(None, "f") == Path("f/progress.json")
    assert progress_path(None, None) is None
    out = tmp_path / "eval.json"
    # The file holds every condition now, and without --figures no episode is driven for them.
    monkeypatch.setattr("agents.evaluate.run_episode", lambda *a, **k: pytest.fail("an episode was driven again"))
    assert main(["evaluate-agent", "--policy", "slow", "--episodes", "1", "--grid", "quick", "--seed", "3",
                 "--course", short_course, "--conditions", ",".join(names), "--json", str(out), "--quiet"]) == 0
    assert "continuing the evaluation kept in" in capsys.readouterr().out and not progress.exists()
    assert json.loads(out.read_text())["conditions"] == json.loads(json.dumps(whole["conditions"]))


def test_an_evaluation_is_known_by_its_noise_files_and_machine(street_hum_demand, tmp_path, monkeypatch):
    # Recordings replaced in a DEMAND folder, or a resume on another machine or torch build, had
    # reused the rows of the noise, or the machine, they were measured with.
    import shutil

    import agents.evaluate as evaluation

    demand = tmp_path / "demand"
    shutil.copytree(street_hum_demand, demand)

    def key():
        return evaluation._progress_key("slow", "belief", 1, 3, "quick", "random", demand, {"clean": "clean"}, None)

    before = key()
    assert before["machine"]["torch"] and "cpu_count" not in before["machine"]
    (demand / "STRAFFIC" / "ch01.wav").write_bytes((street_hum_demand / "STRAFFIC" / "ch01.wav").read_bytes()[:-2] + b"\1\1")
    assert key()["demand_sha256"] != before["demand_sha256"]
    monkeypatch.setattr(evaluation, "_machine", lambda: {**before["machine"], "torch": "0.0"})
    assert key()["machine"] != before["machine"]


@pytest.mark.parametrize("same", [True, False])
def test_every_in_training_evaluation_drives_the_same_courses(short_course, same, tmp_path):
    # SB3's EvalCallback drives the evaluation environment's next courses each time: DIR/best was
    # the model that met the easiest courses as much as the best one. Here the weights do not
    # change between two evaluations, so only the courses can move the returns.
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.logger import configure

    from agents.train import AgentConfig, _vec_env, same_courses_evaluation

    env = _vec_env(AgentConfig(obs_mode="oracle", env_kwargs={"course": short_course}, vec_env="dummy"), 1, 10_007)
    try:
        model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu")
        model.set_logger(configure(str(tmp_path / "log"), []))  # None: SB3 makes a folder in /tmp
        kw = dict(n_eval_episodes=2, eval_freq=1, deterministic=True, verbose=0, log_path=str(tmp_path))
        callback = same_courses_evaluation(env, 10_007, **kw) if same else EvalCallback(env, **kw)
        callback.init_callback(model)
        for _ in range(2):
            callback.on_step()
        first, second = callback.evaluations_results
        assert (first == second) == same  # SB3's own: other courses, other returns
    finally:
        env.close()


def test_tiny_ppo_beats_constant_slow(tmp_path):
    # The default run's one check that SB3 PPO learns (about 16 s): 1,024 steps give returns of
    # 1.2-1.5 on two courses against -0.6 for the slow rule, over training seeds 0-2.
    from agents.train import AgentConfig, train_agent

    easy = [["asphalt", 3.0], ["linoleum", 3.0]]
    env_kwargs = {"course": easy, "belief_source": "oracle"}
    cfg = AgentConfig(obs_mode="oracle", timesteps=1024, n_envs=1, out=str(tmp_path / "ppo"), env_kwargs=env_kwargs,
                      n_steps=256, eval_every=10**9, checkpoint_every=512, vec_env="dummy")
    path = train_agent(cfg, progress=False)
    ppo, _ = load_policy(str(path))
    slow, _ = load_policy("slow")
    returns = {}
    for name, pol in (("ppo", ppo), ("slow", slow)):
        env = SpeedAdaptEnv(obs_mode="oracle", **env_kwargs)
        returns[name] = run_episode(env, pol, seed=3).reward.sum()
        env.close()
    assert returns["ppo"] > returns["slow"]
    assert (tmp_path / "ppo" / "checkpoints").is_dir() and list((tmp_path / "ppo" / "tb").rglob("events*"))
    assert not (tmp_path / "ppo" / "eval").exists() and not (tmp_path / "ppo" / "best").exists()  # no evaluation ran


def test_resume_seeds_avoid_the_runs_own_and_the_held_out_courses():
    from agents.evaluate import EVAL_SEED
    from agents.train import resume_seed

    for seed in (0, 7, 10**6, 2**30):  # 2**30: the run's own seeds inside the hashed range
        seeds = {resume_seed(seed, steps, 4) for steps in range(5000, 200_001, 5000)}
        assert len(seeds) == 40  # a new seed for every resume
        for s in seeds:  # the run's first courses, its evaluation environment's, evaluate-agent's held-out ones
            assert not (seed <= s < seed + 4 or s == seed + 10_000 or EVAL_SEED <= s < 2**20) and s + 4 <= 2**31
    assert resume_seed(0, 5000, 4) == resume_seed(0, 5000, 4)  # reproducible


def test_train_agent_says_wrote_only_when_it_wrote(tmp_path, capsys, monkeypatch):
    import agents.train

    out = tmp_path / "ppo"
    out.mkdir()
    (out / "model.json").write_text("{}")

    def finished(cfg, resume, progress):  # a finished run resumed: nothing trained, nothing written
        print("nothing to train: ...")
        return out / "model.zip"

    monkeypatch.setattr(agents.train, "train_agent", finished)
    assert main(["train-agent", "--out", str(out), "--resume", "--quiet"]) == 0
    assert capsys.readouterr().out == "nothing to train: ...\n"  # 0.21.0 went on: "wrote .../model.zip and ..."

    def trained(cfg, resume, progress):
        (out / "model.json").write_text('{"timesteps": 1}')
        os.utime(out / "model.json", ns=(1, 1))  # another time stamp, whatever the file system's resolution
        return out / "model.zip"

    monkeypatch.setattr(agents.train, "train_agent", trained)
    assert main(["train-agent", "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {out / 'model.zip'} and {out / 'model.json'}")


def test_train_agent_resumes_from_the_newest_readable_checkpoint(tmp_path, short_course, capsys):
    from agents.train import AgentConfig, resume_seed, train_agent

    out = tmp_path / "ppo"
    kw = dict(obs_mode="oracle", n_envs=1, out=str(out), env_kwargs={"course": short_course, "belief_source": "oracle"},
              n_steps=32, eval_every=10**9, checkpoint_every=32, vec_env="dummy")
    train_agent(AgentConfig(timesteps=96, **kw), progress=False)
    ckpts = out / "checkpoints"
    names = ["model_32_steps.zip", "model_64_steps.zip", "model_96_steps.zip"]
    assert sorted(p.name for p in ckpts.iterdir()) == names  # written atomically: no temporary file left
    (out / "model.zip").unlink()  # a killed run leaves none (a finished one is resumed from it, below)
    newest = ckpts / names[-1]
    newest.write_bytes(newest.read_bytes()[:1000])  # what a kill in the middle of a plain save leaves
    from stable_baselines3.common.vec_env import DummyVecEnv

    seeded, real_seed = [], DummyVecEnv.seed
    with pytest.MonkeyPatch.context() as mp:  # the resumed run's environments get new seeds (not its first courses)
        mp.setattr(DummyVecEnv, "seed", lambda self, seed=None: seeded.append(seed) or real_seed(self, seed))
        train_agent(AgentConfig(timesteps=128, **kw), resume=True, progress=False)
    assert seeded[-1] == resume_seed(0, 64, 1)  # from --seed 0 and the steps done, after SB3's own seeding on load
    said = capsys.readouterr().out
    assert re.search(r"skipping .*model_96_steps.zip: truncated or corrupt", said), said
    assert re.search(r"resuming from .*model_64_steps.zip \(64 steps done\)", said), said
    assert json.loads((out / "model.json").read_text())["timesteps"] == 128
    # The damaged one rewritten; the oldest removed, as the newest three stay (keep_checkpoints).
    assert sorted(p.name for p in ckpts.iterdir()) == sorted([*names[1:], "model_128_steps.zip"])
    assert newest.stat().st_size > 1000
    # A finished run extended with --resume goes on from its model.zip: the checkpoint of 128 steps
    # was written before the last rollout's update (it resumed from there before session 25).
    train_agent(AgentConfig(timesteps=160, **kw), resume=True, progress=False)
    assert re.search(r"resuming from .*ppo/model.zip \(128 steps done\)", capsys.readouterr().out)
    assert json.loads((out / "model.json").read_text())["timesteps"] == 160
    card = (out / "model.json").read_bytes()
    assert train_agent(AgentConfig(timesteps=160, **kw), resume=True, progress=False) == out / "model.zip"
    assert "nothing to train: " in capsys.readouterr().out and (out / "model.json").read_bytes() == card  # kept
    with pytest.raises(ValueError, match=r"model_160_steps.zip is a PPO checkpoint; resume it with --algo ppo"):
        train_agent(AgentConfig(algo="sac", timesteps=160, **kw), resume=True, progress=False)
    # Oracle and belief observe the same 14 numbers: the run card, not SB3, tells them apart.
    with pytest.raises(ValueError, match=r"settings differ from the interrupted run's .*run.json\): obs_mode: the "
                                         r"run has 'oracle', this command 'belief'; gamma: the run has 0.95, this "
                                         r"command 0.9\. Resume with the run's settings"):
        train_agent(AgentConfig(timesteps=160, **{**kw, "obs_mode": "belief", "gamma": 0.9}), resume=True,
                    progress=False)
    with pytest.raises(ValueError, match=r"env_kwargs: the run has .*'oracle'"):
        train_agent(AgentConfig(timesteps=160, **{**kw, "env_kwargs": {"course": short_course}}), resume=True,
                    progress=False)
    card = json.loads((out / "run.json").read_text())
    assert card["env_kwargs"] == kw["env_kwargs"]  # JSON values: pasteable into --env-kwargs
    (out / "run.json").write_text('{"obs_mode": ')
    with pytest.raises(ValueError, match=r"the run card .*run.json is damaged .*delete it to resume unchecked"):
        train_agent(AgentConfig(timesteps=160, **kw), resume=True, progress=False)
    (out / "run.json").unlink()  # a run of a version before the card: SB3's space check still holds
    with pytest.raises(ValueError, match=r"does not fit these environments .*--obs-mode"):
        train_agent(AgentConfig(timesteps=160, **{**kw, "obs_mode": "blind"}), resume=True, progress=False)
    (out / "model.zip").unlink()
    for path in ckpts.iterdir():
        path.write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="no readable checkpoint in"):
        train_agent(AgentConfig(timesteps=160, **kw), resume=True, progress=False)


def test_a_resumed_run_compares_environment_arguments_as_json_values():
    from agents.train import _same_setting

    assert _same_setting({"weights": {"slip": 2}}, {"weights": {"slip": 2.0}})  # was refused: '2' != '2.0'
    assert not _same_setting({"weights": {"slip": 2}}, {"weights": {"slip": 3}})
    assert not _same_setting({"snr_db": 0}, {"snr_db": 0, "noise": "street"})
    # Cards before 0.20.0 held each argument as its str: a run of theirs resumes with the same arguments.
    assert _same_setting({"weights": "{'slip': 2}", "snr_db": "0"}, {"weights": {"slip": 2}, "snr_db": 0})
    assert not _same_setting({"snr_db": "0"}, {"snr_db": 10})


def test_a_dataclass_belief_source_keeps_its_class_on_the_card():
    # Only the environment's own dataclasses become dicts of their fields: a user's dataclass belief
    # source became a bare {"alpha": 0.5}, so two classes of the same fields resumed as the same,
    # and the card's value was a dict the environment does not take (0.28.0 stored its str).
    import dataclasses

    from agents.train import _as_json

    @dataclasses.dataclass
    class Smoothed:
        alpha: float = 0.5

        def __call__(self, clip):
            return np.full(9, 1 / 9)

    @dataclasses.dataclass
    class Other(Smoothed):
        pass

    assert _as_json({"belief_source": Smoothed()})["belief_source"].endswith("Smoothed(alpha=0.5)")
    assert _as_json({"belief_source": Smoothed()}) != _as_json({"belief_source": Other()})


def test_an_old_cards_course_resumes_given_the_dicts_of_its_segments():
    # A card before 0.29.0 held a course's Segments as their str; README says such a run resumes
    # given the objects again or the dicts of their fields (the new card's form): the dicts were refused.
    from agents.train import _as_json, _old_env_kwargs, _same_arguments
    from terrain_gym.courses import Segment

    course = [Segment("asphalt", 2.0), Segment("cobble", 2, turn_deg=90.0)]
    old_card = {"course": [str(s) for s in course], "belief_source": "oracle"}
    for given in ({"course": course, "belief_source": "oracle"},
                  {"course": [dataclasses_asdict(s) for s in course], "belief_source": "oracle"}):
        new = _as_json(given)
        assert _same_arguments(old_card, new, _old_env_kwargs(given, eval_env=None)), given
    other = {"course": [dataclasses_asdict(Segment("asphalt", 3.0)), dataclasses_asdict(course[1])],
             "belief_source": "oracle"}
    assert not _same_arguments(old_card, _as_json(other), _old_env_kwargs(other, eval_env=None))


def dataclasses_asdict(obj):
    import dataclasses

    return json.loads(json.dumps(dataclasses.asdict(obj)))  # as a card's JSON holds it


def test_the_card_stores_dataclass_arguments_as_fields_that_env_kwargs_takes_back(tmp_path, short_course):
    # A RewardWeights, SimConfig or MicrophoneSpec given from Python was stored as its repr, which
    # --env-kwargs refused ("weights must be a RewardWeights or a dict of its fields, got str").
    import dataclasses

    from agents.train import AgentConfig, make_env_fn, train_agent
    from terrain_gym.audio.microphones import MICROPHONES
    from terrain_gym.controller import PursuitConfig
    from terrain_gym.courses import Segment
    from terrain_gym.envs.costs import RewardWeights
    from terrain_gym.envs.speed_adapt import ENV_SIM_CONFIG

    weights = RewardWeights(slip=2.5, speed_limits_mps=(("wood", 0.4),))
    sim = dataclasses.replace(ENV_SIM_CONFIG, max_speed_mps=1.5, pursuit=PursuitConfig(lookahead_m=0.5))
    mic = dataclasses.replace(MICROPHONES["phone"], name="mine", agc=True)
    course = [Segment("asphalt", 2.0), Segment("cobble", 2.0)]
    objects = {"course": course, "belief_source": "oracle", "weights": weights, "sim_config": sim, "microphone": mic}
    out = tmp_path / "run"
    kw = dict(obs_mode="oracle", n_envs=1, out=str(out), n_steps=32, eval_every=10**9, checkpoint_every=32,
              vec_env="dummy")
    train_agent(AgentConfig(timesteps=32, env_kwargs=objects, **kw), progress=False)
    card = json.loads((out / "run.json").read_text())
    assert card["env_kwargs"]["sim_config"]["pursuit"] == dataclasses.asdict(sim.pursuit)  # nested: a dict
    assert card["env_kwargs"]["microphone"]["wheel_distance_m"] == list(mic.wheel_distance_m)
    pasted = json.loads(json.dumps(card["env_kwargs"]))  # what README says to give --env-kwargs again
    env = make_env_fn("oracle", pasted, 0, 0)().unwrapped
    assert (env.weights, env.sim_config, env.microphone) == (weights, sim, mic)
    assert env._course_definition[1] == tuple(course)
    env.close()
    # The pasted arguments resume the run: the same settings as the objects it was trained with.
    train_agent(AgentConfig(timesteps=64, env_kwargs=pasted, **kw), resume=True, progress=False)
    assert json.loads((out / "model.json").read_text())["env_kwargs"] == card["env_kwargs"]

    # A card written before 0.29.0 held each of these objects as its repr: its run still resumes,
    # given the objects again or the dicts of their fields; other values are refused by name.
    old = {**card, "env_kwargs": {**card["env_kwargs"], "course": [repr(s) for s in course],
                                  **{k: repr(objects[k]) for k in ("weights", "sim_config", "microphone")}}}
    (out / "run.json").write_text(json.dumps(old))
    train_agent(AgentConfig(timesteps=96, env_kwargs=objects, **kw), resume=True, progress=False)
    (out / "run.json").write_text(json.dumps(old))  # a resumed run writes the card anew
    train_agent(AgentConfig(timesteps=128, env_kwargs={**pasted, "course": course}, **kw), resume=True,
                progress=False)
    (out / "run.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match=r"settings differ .*env_kwargs: the run has .*RewardWeights\(progress=1.0"):
        train_agent(AgentConfig(timesteps=160, env_kwargs={**objects, "weights": {"slip": 3.0}}, **kw),
                    resume=True, progress=False)


def test_a_python_object_among_the_environment_arguments_resumes(tmp_path):
    # A belief source given as a function was stored as "<function f at 0x7f...>", which no later
    # process reproduces, so --resume of such a run was always refused.
    import subprocess
    import sys

    from agents.train import _as_json, _check_resumed_card
    from terrain_gym.beliefs import check_belief

    card = {"obs_mode": "belief", "obs_kwargs": {}, "env_kwargs": _as_json({"belief_source": check_belief}),
            "config": {"gamma": 0.99, "n_steps": 64, "buffer_size": 1000}}
    assert card["env_kwargs"] == {"belief_source": "terrain_gym.beliefs:check_belief"}
    (tmp_path / "run.json").write_text(json.dumps(card))
    script = ("import json; from agents.train import _as_json; from terrain_gym.beliefs import check_belief as u; "
              "print(json.dumps(_as_json({'belief_source': u, 'mic': object()})))")
    other = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    env_kwargs = json.loads(other)
    assert env_kwargs["mic"] == "builtins:object instance"
    _check_resumed_card(tmp_path / "run.json", {**card, "env_kwargs": {"belief_source": env_kwargs["belief_source"]}})
    with pytest.raises(ValueError, match="settings differ"):
        _check_resumed_card(tmp_path / "run.json", {**card, "env_kwargs": _as_json({"belief_source": print})})
    one, two = (lambda clip: 1), (lambda clip: 2)  # lambdas share a qualname: told apart by their line
    assert _as_json([one])[0].endswith(f"<lambda>@test_agents.py:{one.__code__.co_firstlineno}")
    assert _as_json([one]) == _as_json([one]) and (_as_json([one]) != _as_json([two])) == (
        one.__code__.co_firstlineno != two.__code__.co_firstlineno)


def test_env_kwargs_take_a_belief_source_by_the_name_its_card_stores(tmp_path, short_course, monkeypatch):
    # The card stores a function or class belief source as "module:qualname" (an instance as
    # "module:Class instance"), and README says that is the form --env-kwargs takes; the
    # environment read it as a checkpoint path ("classifier checkpoint ... does not exist").
    from agents.train import _as_json, make_env_fn

    (tmp_path / "my_hearing.py").write_text(
        "import numpy as np\n"
        "class Uniform:\n    def reset(self): pass\n    def __call__(self, clip): return np.full(9, 1 / 9)\n"
        "def uniform(clip):\n    return np.full(9, 1 / 9)\n"
        "class NeedsArgs(Uniform):\n    def __init__(self, k): pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_hearing

    assert _as_json({"b": my_hearing.uniform, "c": my_hearing.Uniform()}) == {
        "b": "my_hearing:uniform", "c": "my_hearing:Uniform instance"}
    made = []
    for spec in ("my_hearing:Uniform", "my_hearing:Uniform", "my_hearing:Uniform instance", "my_hearing:uniform"):
        env = make_env_fn("belief", {"belief_source": spec, "course": short_course}, 0, 0)()
        made.append(env.unwrapped.belief_source)
        env.reset(seed=0)  # the Monitor's own reset
        assert env.step(np.zeros(1, dtype=np.float32))[4]["belief"] == pytest.approx(np.full(9, 1 / 9))
        env.close()
    assert all(isinstance(source, my_hearing.Uniform) for source in made[:3])
    assert len({id(source) for source in made[:3]}) == 3  # one instance for each environment
    assert made[3] is my_hearing.uniform
    with pytest.raises(ValueError, match="'my_hearing' has no attribute 'Nope'"):
        make_env_fn("belief", {"belief_source": "my_hearing:Nope", "course": short_course}, 0, 0)()
    with pytest.raises(ValueError, match=r"NeedsArgs\(\) failed .*made without arguments"):
        make_env_fn("belief", {"belief_source": "my_hearing:NeedsArgs", "course": short_course}, 0, 0)()
    with pytest.raises(ValueError, match="'my_hearing:uniform' is not a class"):
        make_env_fn("belief", {"belief_source": "my_hearing:uniform instance", "course": short_course}, 0, 0)()
    env = make_env_fn("oracle", {"belief_source": "oracle", "course": short_course}, 0, 0)()  # names stay names
    assert env.unwrapped.belief_source is None
    env.close()


def test_train_agent_names_a_bad_belief_source_without_the_reset_advice(tmp_path, short_course, monkeypatch,
                                                                          capsys):
    # SB3 drives the training environments: the environment's "call reset() before the next step" reached
    # the command line, where there is no reset() to call, and named the source only by its repr.
    from agents.train import make_env_fn

    (tmp_path / "bad_hearing.py").write_text(
        "import numpy as np\n"
        "def three(clip):\n    return np.full(3, 1 / 3)\n"
        "def fails(clip):\n    return 1 / 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    env = make_env_fn("belief", {"belief_source": "bad_hearing:fails", "course": short_course}, 0, 0)()
    env.reset(seed=0)  # the Monitor's own reset
    with pytest.raises(RuntimeError, match=r"^--env-kwargs belief_source 'bad_hearing:fails': belief_source .* raised "
                                           r"ZeroDivisionError: division by zero; training stopped: fix the belief "
                                           r"source, then rerun") as err:
        env.step(np.zeros(1, dtype=np.float32))
    assert isinstance(err.value.__cause__, ZeroDivisionError)  # the source's own traceback, not the environment's
    env.close()
    kwargs = json.dumps({"belief_source": "bad_hearing:three", "course": short_course})
    assert main(["train-agent", "--out", str(tmp_path / "run"), "--envs", "1", "--timesteps", "2", "--quiet",
                 "--env-kwargs", kwargs]) == 2
    said = capsys.readouterr().err
    assert said.startswith("terrain-gym: error: --env-kwargs belief_source 'bad_hearing:three': belief_source "
                           "<function three at ") and "reset()" not in said
    assert ("returned a bad belief: a belief must have shape (9,), got (3,); a belief source must return, for each "
            "200 ms clip, 9 probabilities summing to 1, in the order of terrain_gym.terrains.TERRAIN_NAMES") in said
    # Python's callers of env.step keep the advice.
    bare = SpeedAdaptEnv(course=short_course, belief_source=sys.modules["bad_hearing"].three)
    bare.reset(seed=0)
    with pytest.raises(ValueError, match=r"call reset\(\) before the next step$"):
        bare.step(np.zeros(1, dtype=np.float32))
    bare.close()


def test_train_agent_names_a_belief_source_whose_reset_fails_without_the_reset_advice(tmp_path, short_course,
                                                                                      monkeypatch):
    # A source's reset() that fails: at the environment's first reset (in make_env_fn) or at one SB3 makes
    # between episodes, the error ended in the environment's "fix it, then call reset() again".
    from agents.train import make_env_fn

    (tmp_path / "resetting_hearing.py").write_text(
        "import numpy as np\n"
        "class Fails:\n    def reset(self):\n        raise OSError('model server gone')\n"
        "    def __call__(self, clip):\n        return np.full(9, 1 / 9)\n"
        "class FailsLater(Fails):\n    resets = 0\n    def reset(self):\n        self.resets += 1\n"
        "        if self.resets > 1:\n            super().reset()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    said = (r"^--env-kwargs belief_source 'resetting_hearing:{} instance': belief_source .*: its reset\(\) raised "
            r"OSError: model server gone; the episode cannot start; training stopped: fix the belief source, then rerun")
    with pytest.raises(RuntimeError, match=said.format("Fails")) as err:
        make_env_fn("belief", {"belief_source": "resetting_hearing:Fails instance", "course": short_course}, 0, 0)()
    assert isinstance(err.value.__cause__, OSError) and "call reset()" not in str(err.value)
    env = make_env_fn("belief", {"belief_source": "resetting_hearing:FailsLater instance", "course": short_course}, 0, 0)()
    with pytest.raises(RuntimeError, match=said.format("FailsLater")):
        env.reset(seed=1)  # as SB3 resets it (through the Monitor)
    env.close()


def test_a_worker_that_died_in_training_is_said_in_words(tmp_path, short_course, monkeypatch):
    # A subprocess worker that raised dies printing its error; the parent read a bare EOFError traceback.
    from stable_baselines3 import PPO

    import agents.train
    from agents.train import AgentConfig, train_agent

    vec_env = agents.train._vec_env
    monkeypatch.setattr(agents.train, "_vec_env", lambda cfg, n, seed: vec_env(  # no worker processes started here
        dataclasses.replace(cfg, vec_env="dummy"), n, seed))

    def worker_died(self, *args, **kwargs):
        raise EOFError

    monkeypatch.setattr(PPO, "learn", worker_died)
    cfg = AgentConfig(obs_mode="oracle", n_envs=2, out=str(tmp_path / "run"), n_steps=32, eval_every=10**9,
                      checkpoint_every=10**6, timesteps=64, env_kwargs={"course": short_course, "belief_source": "oracle"})
    with pytest.raises(RuntimeError, match=r"an environment worker process stopped during training \(EOFError; its "
                                           r"own error, if it printed one, is above\)"):
        train_agent(cfg, progress=False)
    with pytest.raises(EOFError):  # in this process (dummy): not a worker's death
        train_agent(dataclasses.replace(cfg, vec_env="dummy", out=str(tmp_path / "run2")), progress=False)


def test_a_script_without_a_main_guard_is_told_what_to_do(tmp_path):
    # Each forkserver worker imports the calling script again; without the guard they fail to start
    # and the parent saw a bare ConnectionResetError, with an empty run folder left behind.
    import subprocess
    import sys

    script = tmp_path / "train_me.py"
    script.write_text("from agents.train import AgentConfig, train_agent\n"
                      f"train_agent(AgentConfig(out={str(tmp_path / 'run')!r}, timesteps=64, n_envs=2, "
                      "eval_every=10_000, checkpoint_every=10_000), progress=False)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600, cwd=tmp_path, check=False)
    assert done.returncode != 0
    # The parent's own error (the workers' tracebacks share the pipe, and one may come after it).
    told = [line for line in done.stderr.splitlines() if line.startswith("RuntimeError: the 2 environment worker")]
    assert len(told) == 1 and "must sit under `if __name__ == \"__main__\":`" in told[0]
    # The workers refuse at once, before any file (0.29.0): one that outlived the parent had made
    # the run folder again after the parent removed it (seen on a loaded machine).
    assert "train_agent was called by a worker process importing the calling script" in done.stderr
    assert not (tmp_path / "run").exists()


def test_ctrl_c_saves_a_checkpoint_and_a_run_folder_is_not_trained_into_afresh(tmp_path, short_course, capsys,
                                                                              monkeypatch):
    from agents.train import AgentConfig, check_env_kwargs, train_agent

    out = tmp_path / "ppo"
    kw = dict(obs_mode="oracle", n_envs=1, out=str(out), env_kwargs={"course": short_course, "belief_source": "oracle"},
              n_steps=32, eval_every=10**9, checkpoint_every=10**6, vec_env="dummy")
    step, calls = SpeedAdaptEnv.step, []

    def interrupted(self, action):  # Ctrl-C at the 45th step, after the first update (32 steps)
        calls.append(1)
        if len(calls) == 45:
            raise KeyboardInterrupt
        return step(self, action)

    monkeypatch.setattr(SpeedAdaptEnv, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_agent(AgentConfig(timesteps=96, **kw), progress=False)
    err = capsys.readouterr().err
    assert re.search(r"interrupted at 44 steps; saved .*model_44_steps.zip\. Continue with the same command and "
                     r"--resume", err), err
    monkeypatch.setattr(SpeedAdaptEnv, "step", step)
    # Before, a new run in a run's folder mixed with the old checkpoints and rewrote its card.
    with pytest.raises(ValueError, match=r"holds a run already \(checkpoints/model_44_steps.zip, ...\): add --resume"):
        train_agent(AgentConfig(timesteps=96, **kw), progress=False)
    train_agent(AgentConfig(timesteps=96, **kw), resume=True, progress=False)
    assert re.search(r"resuming from .*model_44_steps.zip \(44 steps done\)", capsys.readouterr().out)
    assert json.loads((out / "model.json").read_text())["timesteps"] >= 96
    for bad in (0, -3, 2.5, True):  # gymnasium's own check is a bare AssertionError
        with pytest.raises(ValueError, match=r"max_episode_steps must be a whole number >= 1 .*got"):
            check_env_kwargs({"max_episode_steps": bad})


def test_a_damaged_policy_or_card_is_named_as_such(tmp_path):
    from agents.policies import sb3_policy, shipped_policy_path

    whole = shipped_policy_path().read_bytes()
    flipped = bytearray(whole)
    flipped[len(whole) // 2] ^= 0xFF
    for name, data in (("trunc.zip", whole[:3000]), ("flipped.zip", bytes(flipped))):
        (tmp_path / name).write_bytes(data)  # both were "not a stable-baselines3 PPO or SAC model"
        with pytest.raises(ValueError, match=rf"{name} is truncated or corrupt \(.+\); copy it again"):
            sb3_policy(tmp_path / name)
    (tmp_path / "good.zip").write_bytes(whole)
    (tmp_path / "good.json").write_text('{"obs_mode": ')
    with pytest.raises(ValueError, match=r"the card .*good.json of .*good.zip is not valid JSON .*write '\{\"obs_mode\""):
        load_policy(str(tmp_path / "good.zip"))
    # Another model's card: the belief policy's 14 observations against a blind card's 5 (this was
    # SB3's "Unexpected observation shape", raised only after the environment had been built).
    (tmp_path / "good.json").write_text('{"obs_mode": "blind"}')
    with pytest.raises(ValueError, match=r"the card .*good.json of .*good.zip says obs_mode 'blind': 5 observations, "
                                         r"but the model takes 14: the card is another model's"):
        load_policy(str(tmp_path / "good.zip"))
    (tmp_path / "good.json").write_text('{"obs_mode": "audio", "obs_kwargs": {"n_audio_clips": 2}}')
    with pytest.raises(ValueError, match=r"says obs_mode 'audio', n_audio_clips 2: \d+ observations, but the model "
                                         r"takes 14"):
        load_policy(str(tmp_path / "good.zip"))
    (tmp_path / "good.json").write_text('{"obs_mode": "oracle"}')  # the same size: only the card can tell
    assert load_policy(str(tmp_path / "good.zip"))[1] == "oracle"


def test_demo_runs_from_the_installed_package_and_writes_every_file(tmp_path):
    import terrain_gym
    from agents.policies import shipped_policy_path

    assert shipped_policy_path().is_file()  # through importlib.resources, like every asset
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"] == "ppo" and summary["course"].startswith("campus")
    for name in summary["files"]:
        assert (out / name).stat().st_size > 1000, name
    audio, rate = __import__("soundfile").read(out / "demo.wav")
    assert rate == 44_100 and len(audio) == summary["steps"] * 8820
    # Installed without -e (as CI installs it), the package lives outside the checkout, and the
    # policy the demo drove came from the installed package, not from the checkout's assets/.
    package = Path(terrain_gym.__file__).resolve().parent
    checkout = Path(__file__).resolve().parents[1]
    if package.parent != checkout:
        assert package in shipped_policy_path().resolve().parents


def test_train_agent_refuses_bad_settings_before_it_starts(tmp_path, capsys):
    from terrain_gym.cli import main

    out = tmp_path / "agent"
    for extra, message in (
        (["--gamma", "2"], r"--gamma must be a discount in \(0, 1\]"),
        (["--env-kwargs", "[1]"], "--env-kwargs must be a JSON object"),
        (["--env-kwargs", "{bad"], "--env-kwargs is not valid JSON"),
        (["--env-kwargs", '{"bogus": 1}'], "takes no argument 'bogus'; it takes: bank, belief_source"),
    ):
        assert main(["train-agent", "--timesteps", "10", "--out", str(out), *extra]) == 2
        assert re.search(message, capsys.readouterr().err), extra
    assert not out.exists()


def test_bad_settings_of_the_agent_api_are_named(tmp_path, short_course):
    from agents.evaluate import Condition
    from agents.policies import belief_rule
    from agents.train import AgentConfig, train_agent
    from terrain_gym.envs.costs import RewardWeights

    for kwargs, message in ((dict(seed=-1), "--seed must be a whole number >= 0"),
                            (dict(n_envs=1.5), "--envs must be a whole number >= 1"),
                            (dict(n_steps=0), "n_steps must be a whole number >= 1"),
                            (dict(n_steps=1, n_envs=1), "PPO needs n_steps x --envs >= 2")):
        with pytest.raises(ValueError, match=message):
            AgentConfig(**kwargs)
    # A typo in the observation mode is told by the environment, not as a broken pipe from its workers.
    with pytest.raises(ValueError, match="obs_mode 'beleif'; choose one of: belief"):
        train_agent(AgentConfig(obs_mode="beleif", timesteps=64, out=str(tmp_path / "a")), progress=False)
    with pytest.raises(ValueError, match="RewardWeights.slip must be a finite number >= 0"):
        train_agent(AgentConfig(timesteps=64, out=str(tmp_path / "w"), env_kwargs={"weights": {"slip": -2}}),
                    progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "w").exists()  # refused before writing anything
    for weights, message in ((dict(progress=float("nan")), "RewardWeights.progress must be a finite number >= 0"),
                             (dict(slip="5"), "RewardWeights.slip must be a finite number")):
        with pytest.raises(ValueError, match=message):
            RewardWeights(**weights)
    # --env-kwargs JSON gives the weights as a dict: taken as RewardWeights, unknown fields named.
    env = SpeedAdaptEnv(course=short_course, belief_source="oracle",
                        weights={"slip": 2.0, "speed_limits_mps": [["wood", 0.4]]})
    assert env.weights == RewardWeights(slip=2.0, speed_limits_mps=(("wood", 0.4),))
    env.close()
    with pytest.raises(ValueError, match="RewardWeights has no field 'slipp'"):
        SpeedAdaptEnv(course=short_course, belief_source="oracle", weights={"slipp": 2.0})
    with pytest.raises(ValueError, match=r"Condition\(noise='street'\) needs a finite snr_db"):
        Condition(noise="street")
    with pytest.raises(ValueError, match="--demand '.*nope' is not a folder"):
        evaluate_agent("slow", episodes=1, grid="clean", course=short_course, demand=tmp_path / "nope")
    with pytest.raises(ValueError, match="is a folder; give the model .zip"):
        load_policy(str(tmp_path))
    (tmp_path / "model.zip").write_bytes(b"PK")  # a card given for its model: named, not "corrupt"
    (tmp_path / "model.json").write_text("{}")
    with pytest.raises(ValueError, match=r"model\.json is the policy's card; give the model beside it, '.*model\.zip'"):
        load_policy(str(tmp_path / "model.json"))
    rule = belief_rule(CostTable.load())
    with pytest.raises(ValueError, match="a belief must be non-negative and sum to 1"):
        rule(None, {"belief": np.full(len(TERRAIN_NAMES), 10 / 9)})  # would ask for 8.8 in [-1, 1] units


def test_sac_checkpoints_keep_the_newest_replay_buffer_for_resume(tmp_path, short_course, capsys):
    from stable_baselines3.common.save_util import load_from_pkl

    from agents.train import AgentConfig, train_agent

    out = tmp_path / "sac"
    ckpts = out / "checkpoints"
    kw = dict(algo="sac", obs_mode="oracle", n_envs=1, out=str(out), buffer_size=1000, eval_every=10**9,
              env_kwargs={"course": short_course, "belief_source": "oracle"}, checkpoint_every=32, vec_env="dummy")
    train_agent(AgentConfig(timesteps=64, **kw), progress=False)
    # Only the newest buffer is kept (SAC's default one pickles to 100+ MB), and no temporary file.
    assert sorted(p.name for p in ckpts.iterdir()) == \
        ["model_32_steps.zip", "model_64_steps.zip", "model_replay_buffer_64_steps.pkl"]
    with pytest.raises(ValueError, match=r"--keep-checkpoints must be a whole number >= 0 \(0 keeps every one\), got -1"):
        AgentConfig(timesteps=64, **{**kw, "keep_checkpoints": -1})
    train_agent(AgentConfig(timesteps=96, **kw), resume=True, progress=False)
    said = capsys.readouterr().out
    # SB3 calls the callback before it stores the step's transition: the buffer of step 64 holds 63.
    assert re.search(r"resuming with its replay buffer .*model_replay_buffer_64_steps.pkl \(63 transitions\)", said), said
    assert load_from_pkl(ckpts / "model_replay_buffer_96_steps.pkl").size() == 63 + 31  # not 31: it was refilled
    assert sorted(p.name for p in ckpts.glob("*.pkl")) == ["model_replay_buffer_96_steps.pkl"]
    # A damaged newest checkpoint is skipped; the one loaded (64 steps) has no buffer left, and that is said.
    (ckpts / "model_96_steps.zip").write_bytes(b"")
    (out / "model.zip").unlink()  # a killed run leaves none
    train_agent(AgentConfig(timesteps=96, **kw), resume=True, progress=False)
    said = capsys.readouterr().out
    assert re.search(r"resuming from .*model_64_steps.zip", said), said
    assert "model_replay_buffer_64_steps.pkl is missing; the run resumes without its replay buffer" in said, said


def test_checkpoints_and_the_best_model_find_the_run_card(tmp_path, short_course, capsys):
    from agents.train import AgentConfig, train_agent

    out = tmp_path / "oracle"
    cfg = AgentConfig(obs_mode="oracle", timesteps=40, n_envs=1, out=str(out), n_steps=32, eval_every=32,
                      eval_episodes=1, checkpoint_every=32, vec_env="dummy",
                      env_kwargs={"course": short_course, "belief_source": "oracle"})
    train_agent(cfg, progress=False)
    assert "Eval num_timesteps" not in capsys.readouterr().out  # --quiet: EvalCallback's lines too (before 0.20.0)
    assert (out / "eval" / "evaluations.npz").is_file()  # where they are kept
    assert json.loads((out / "model.json").read_text())["timesteps"] == 64  # 40 steps: two whole rollouts of 32
    assert [p.name for p in (out / "best").iterdir()] == ["best_model.zip"]  # written atomically, no temporary left
    (out / "model.zip").unlink()
    (out / "model.json").unlink()  # what a run stopped before its end leaves: the run card only
    best = out / "best" / "best_model.zip"
    for path in (out / "checkpoints" / "model_32_steps.zip", best):
        assert load_policy(str(path))[1] == "oracle"  # the size alike fits belief, the mode it was guessed as
    (out / "run.json").unlink()
    with pytest.raises(ValueError, match=r"has no card .* belief and oracle alike; write '\{\"obs_mode\": \"oracle\"\}'"):
        load_policy(str(best))
    (out / "best" / "best_model.json").write_text('{"obs_mode": "oracle"}')  # as the message says
    assert load_policy(str(best))[1] == "oracle"


def test_evaluate_agent_observes_as_the_policy_was_trained(tmp_path, short_course):
    from agents.train import AgentConfig, train_agent

    out = tmp_path / "audio"
    cfg = AgentConfig(obs_mode="audio", timesteps=32, n_envs=1, out=str(out), n_steps=32, eval_every=10**9,
                      checkpoint_every=10**9, vec_env="dummy",
                      env_kwargs={"course": short_course, "belief_source": "oracle", "n_audio_clips": 1})
    path = train_agent(cfg, progress=False)
    policy, obs_mode = load_policy(str(path))
    assert obs_mode == "audio" and policy.obs_kwargs == {"n_audio_clips": 1}
    # Only what shapes the observation is carried: the condition's classifier and course, not the training's.
    result, _ = evaluate_agent(str(path), episodes=1, grid="clean", course=short_course)
    assert result["obs_mode"] == "audio" and list(result["conditions"]) == ["clean/clean"]
    (out / "model.json").unlink()
    (out / "run.json").unlink()
    assert load_policy(str(path))[0].obs_kwargs == {"n_audio_clips": 1}  # no card: an audio size tells the clips


def test_an_interrupted_demo_leaves_no_empty_out_folder(tmp_path, monkeypatch):
    from agents.demo import run_demo
    from terrain_gym.envs import rollout

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(rollout, "run_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_demo(tmp_path / "new" / "demo", progress=False)
    assert not (tmp_path / "new" / "demo").exists()  # 0.21.0 left it, empty
    (tmp_path / "kept").mkdir()
    with pytest.raises(KeyboardInterrupt):
        run_demo(tmp_path / "kept", progress=False)
    assert (tmp_path / "kept").is_dir()  # a folder that was there stays


def test_demo_checks_its_out_folder_before_the_episode(tmp_path, monkeypatch, capsys):
    from terrain_gym.envs import rollout

    monkeypatch.setattr(rollout, "run_episode", lambda *a, **k: pytest.fail("the episode ran before --out was checked"))
    blocker = tmp_path / "file"
    blocker.write_text("")
    for out, message in ((blocker / "demo", "--out: cannot write to folder"), (blocker, "is a file; give a folder")):
        assert main(["demo", "--out", str(out), "--quiet"]) == 1
        assert message in capsys.readouterr().err


@pytest.mark.parametrize("n_steps, n_envs, done, end", [(256, 2, 0, 1024), (256, 2, 512, 1024), (None, 3, 0, 1002),
                                                        (256, 1, 1200, 1200)])
def test_the_training_bar_counts_to_where_training_stops(n_steps, n_envs, done, end):
    from types import SimpleNamespace

    from agents.train import _progress_callback

    # PPO completes whole rollouts of n_steps x envs (1000 steps asked: 1024), SAC steps every environment at once.
    model = SimpleNamespace(n_envs=n_envs, num_timesteps=done, get_env=lambda: None, logger=None,
                            **({"n_steps": n_steps} if n_steps else {}))
    callback = _progress_callback(1000, done, enabled=False)
    callback.init_callback(model)
    callback.on_training_start({}, {})
    assert callback.bar.total == end
    callback.on_training_end()


def test_a_resumed_run_keeps_its_evaluations_and_their_best(tmp_path, capsys):
    from types import SimpleNamespace

    from agents.train import _continue_evaluations

    path = tmp_path / "evaluations.npz"
    np.savez(path, timesteps=[512, 1024, 1536], results=[[0.5, 0.7], [2.0, 1.0], [3.0, 3.0]],
             ep_lengths=[[10, 12], [11, 11], [9, 9]])
    fresh = SimpleNamespace(evaluations_timesteps=[], evaluations_results=[], evaluations_length=[],
                            evaluations_successes=[], best_mean_reward=-np.inf)
    _continue_evaluations(fresh, path, steps_done=1100)  # resumed from a checkpoint of 1100 steps
    assert fresh.evaluations_timesteps == [512, 1024]  # the one after the checkpoint is dropped
    assert fresh.evaluations_results == [[0.5, 0.7], [2.0, 1.0]] and fresh.evaluations_length == [[10, 12], [11, 11]]
    assert fresh.best_mean_reward == 1.5  # DIR/best is replaced only by a better evaluation (it was by any)
    path.write_bytes(b"not an npz")
    _continue_evaluations(fresh, path, steps_done=1100)
    assert "evaluations.npz is unreadable" in capsys.readouterr().out


def test_a_progress_file_gives_its_nans_back(tmp_path):
    # JSON files are strict since 0.28.0: an unfinished episode's NaN completion time is written
    # as null, and a resumed evaluation's table and means need it as NaN again.
    from agents.evaluate import PROGRESS_FORMAT, format_table, read_progress
    from terrain_gym.fileio import write_json

    row = {"return": 1.5, "completion_time_s": math.nan, "mean_speed_mps": 0.4, "vibration_over_limit": 0.0,
           "over_speed_limit": 0.0, "mean_slip_mps": 0.01, "stuck": 1.0, "belief_accuracy": math.nan,
           "classifier": "clean", "noise": "none", "snr_db": None, "microphone": "shotgun", "returns": [1.5]}
    key = {"policy": "slow"}
    path = tmp_path / "p.progress.json"
    write_json(path, {"format": PROGRESS_FORMAT, "evaluation": key, "conditions": {"clean/clean": row}})
    assert "NaN" not in path.read_text()
    back = read_progress(path, key)["clean/clean"]
    assert math.isnan(back["completion_time_s"]) and math.isnan(back["belief_accuracy"])
    assert back["snr_db"] is None and back["return"] == 1.5 and back["returns"] == [1.5]
    assert "nan" in format_table({"conditions": {"clean/clean": back}})  # a None had raised a TypeError
