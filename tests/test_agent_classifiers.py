"""Agents: a user's own classifier (belief source) beside the shipped DCNN-ST through evaluate-agent."""

from __future__ import annotations

import json
import re
import sys
from typing import ClassVar

import numpy as np
import pytest

from agents.evaluate import (
    check_classifier_name,
    condition_grid,
    evaluate_agent,
    robustness_figure,
    select_conditions,
)
from terrain_gym.cli import main
from terrain_gym.terrains import TERRAIN_NAMES

ASPHALT = TERRAIN_NAMES.index("asphalt")


class AlwaysAsphalt:
    """A user's belief source: always asphalt (nearly sure); records each instance, its resets and calls."""

    classes = TERRAIN_NAMES
    made: ClassVar[list[AlwaysAsphalt]] = []

    def __init__(self) -> None:
        self.resets = 0
        self.calls = 0
        AlwaysAsphalt.made.append(self)

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, clip: np.ndarray) -> np.ndarray:
        assert clip.shape == (8820,) and clip.dtype == np.float32
        self.calls += 1
        belief = np.full(len(TERRAIN_NAMES), 0.02)
        belief[ASPHALT] = 1.0 - 0.02 * (len(TERRAIN_NAMES) - 1)
        return belief


class WrongClasses(AlwaysAsphalt):
    classes = ("asphalt", "grass")


@pytest.fixture
def made():
    AlwaysAsphalt.made.clear()
    yield AlwaysAsphalt.made
    AlwaysAsphalt.made.clear()


@pytest.fixture
def short_course(tmp_path):
    path = tmp_path / "short.json"
    path.write_text(json.dumps([["asphalt", 2.0], ["cobble", 2.0], ["grass_medium_high", 2.0]]))
    return str(path)


def test_a_user_factory_is_evaluated_beside_the_shipped_model(short_course, made):
    # The slow rule ignores beliefs: both rows drive the same course the same way, only the beliefs differ.
    result, logs = evaluate_agent("slow", episodes=1, grid="clean", course=short_course,
                                  classifiers={"clean": "clean", "mine": AlwaysAsphalt})
    assert list(result["conditions"]) == ["clean/clean", "mine/clean"]
    assert result["classifiers"] == {"clean": "clean", "mine": f"{__name__}:AlwaysAsphalt"}
    mine, clean = result["conditions"]["mine/clean"], result["conditions"]["clean/clean"]
    assert mine["classifier"] == "mine" and mine["return"] == clean["return"]
    log = logs["mine/clean"]
    on = log.terrain_index >= 0
    share = float(np.mean(log.terrain_index[on] == ASPHALT))
    assert 0.1 < share < 0.9  # the course is not all asphalt: the accuracy below tells the beliefs apart
    assert mine["belief_accuracy"] == pytest.approx(share, abs=1e-12)
    assert mine["belief_accuracy"] < clean["belief_accuracy"]
    assert len(made) == 1 and made[0].resets == 1 and made[0].calls > 0
    assert json.loads(json.dumps(result)) == result  # JSON-ready, the factory recorded by name
    # Without classifiers, the grid is the shipped one, as before.
    assert [c.name for c in condition_grid("clean")] == ["clean/clean"]
    assert [c.classifier for c in condition_grid("quick")][::3] == ["clean", "noise-aware", "mic-robust"]


def test_each_condition_gets_a_fresh_source(short_course, made):
    names = ["mine/clean", "mine/clean/phone"]
    assert [c.name for c in select_conditions("quick", names, ["mine"])] == names
    result, _ = evaluate_agent("slow", episodes=1, grid="quick", course=short_course, conditions=names,
                               classifiers={"mine": AlwaysAsphalt})
    assert list(result["conditions"]) == names
    assert len(made) == 2 and made[0] is not made[1]  # one per condition, none made to spare
    assert [s.resets for s in made] == [1, 1] and all(s.calls > 0 for s in made)


class NeedsArguments(AlwaysAsphalt):
    def __init__(self, weights: str) -> None:
        super().__init__()


class TurnsNaN(AlwaysAsphalt):
    def __call__(self, clip: np.ndarray) -> np.ndarray:
        return np.full(len(TERRAIN_NAMES), np.nan) if self.calls >= 3 else super().__call__(clip)


class FailsMidway(AlwaysAsphalt):
    def __call__(self, clip: np.ndarray) -> np.ndarray:
        return 1 / 0 if self.calls >= 3 else super().__call__(clip)


def test_a_bad_belief_mid_run_names_the_condition_and_episode(short_course, made):
    with pytest.raises(ValueError, match=r"condition nan/clean \(classifier nan\), episode 1 of 2 \(course seed 5\): "
                                         r"belief_source .* returned a bad belief: a belief must be finite") as err:
        evaluate_agent("slow", episodes=2, grid="clean", course=short_course, seed=5, conditions=["nan/clean"],
                       classifiers={"nan": TurnsNaN})
    # The environment's "call reset() before the next step" is left out: the evaluation drives (and closes) it,
    # and on the command line there is no reset() to call.
    assert "reset()" not in str(err.value) and str(err.value).endswith("(diverged weights, or a division by zero on a "
                                                                       "silent clip)")
    with pytest.raises(RuntimeError, match=r"condition fails/clean .*: belief_source .* raised ZeroDivisionError: "
                                           r"division by zero$"):
        evaluate_agent("slow", episodes=1, grid="clean", course=short_course, conditions=["fails/clean"],
                       classifiers={"fails": FailsMidway})


class ResetFails(AlwaysAsphalt):
    def reset(self) -> None:
        raise OSError("model server gone")


def test_a_belief_source_whose_reset_fails_is_said_without_the_reset_advice(short_course, made):
    # The environment's "fix it, then call reset() again" is no advice on the command line either.
    with pytest.raises(RuntimeError, match=r"^condition bad/clean \(classifier bad\), episode 1 of 1 \(course seed 3\): "
                                           r"belief_source .*: its reset\(\) raised OSError: model server gone; the "
                                           r"episode cannot start$"):
        evaluate_agent("slow", episodes=1, grid="clean", course=short_course, seed=3, conditions=["bad/clean"],
                       classifiers={"bad": ResetFails})


class GoesBad(AlwaysAsphalt):
    """Asphalt beliefs until ``broken`` is set: a user's source edited between a run and its resumption."""

    broken: ClassVar[bool] = False

    def __call__(self, clip: np.ndarray) -> np.ndarray:
        return np.full(3, 1 / 3) if GoesBad.broken else super().__call__(clip)


def test_the_resumed_figures_replay_names_its_episode_without_the_reset_advice(short_course, tmp_path, made,
                                                                                monkeypatch):
    # A resumed evaluation drives the headline condition's first episode again for the figures; a bad
    # belief there ended in the environment's "call reset() before the next step", which no caller of
    # evaluate-agent can act on, and named no condition.
    progress = tmp_path / "eval.progress.json"
    kw = {"episodes": 1, "grid": "clean", "course": short_course, "seed": 7, "conditions": ["mine/clean"],
          "classifiers": {"mine": GoesBad}, "progress": progress}
    evaluate_agent("slow", **kw, first_logs=False)  # the condition finished and kept
    monkeypatch.setattr(GoesBad, "broken", True)
    with pytest.raises(ValueError, match=r"^the figures' replay of condition mine/clean \(classifier mine\), episode 1 "
                                         r"\(course seed 7\): belief_source .* returned a bad belief: a belief must "
                                         r"have shape \(9,\), got \(3,\)") as err:
        evaluate_agent("slow", **kw)
    assert "reset()" not in str(err.value)


def test_an_error_that_takes_more_than_a_message_keeps_its_context(short_course, monkeypatch):
    import agents.evaluate

    def decode_fails(*args, **kwargs):  # UnicodeDecodeError(str) alone raised TypeError, losing the error
        raise UnicodeDecodeError("utf-8", b"\x80", 0, 1, "invalid start byte")

    monkeypatch.setattr(agents.evaluate, "run_episode", decode_fails)
    with pytest.raises(ValueError, match=r"condition slow/clean .*episode 1 of 1 .*: 'utf-8' codec can't decode"):
        evaluate_agent("slow", episodes=1, grid="clean", course=short_course, conditions=["slow/clean"],
                       classifiers={"slow": "oracle"})


def test_bad_classifiers_are_refused_before_any_episode(short_course, tmp_path, made):
    for bad in ("", "a/b", "a,b", " mine", 3):
        with pytest.raises(ValueError, match="cannot name conditions.*without '/', ','"):
            check_classifier_name(bad)
        with pytest.raises(ValueError, match="cannot name conditions"):
            evaluate_agent("slow", episodes=1, grid="clean", course=short_course, classifiers={bad: "clean"})
    with pytest.raises(ValueError, match="'mine' given twice"):
        condition_grid("clean", ["mine", "mine"])
    with pytest.raises(ValueError, match="classifiers is empty"):
        condition_grid("quick", [])
    with pytest.raises(ValueError, match="classifiers is the string 'mine'"):
        select_conditions("clean", None, "mine")
    with pytest.raises(ValueError, match="unknown condition.*choose from: mine/clean, mine/street@0dB"):
        select_conditions("quick", ["clean/clean"], ["mine"])
    cases = (
        ({"mine": lambda: 3}, ValueError, "classifier 'mine': its factory .*<lambda> returned int '3', not a belief"),
        ({"mine": lambda: "clean"}, ValueError, "returned str 'clean', not a belief source"),
        ({"mine": AlwaysAsphalt()}, ValueError,
         r"'mine': an instance of .*AlwaysAsphalt was called with no arguments, as a factory.*not a belief source itself"),
        ({"mine": NeedsArguments}, ValueError,
         r"'mine': the class .*NeedsArguments was called with no arguments.* a function returning NeedsArguments\(\.\.\.\)"),
        ({"mine": WrongClasses}, ValueError, r"'mine' \(from .*WrongClasses\): .* for classes \('asphalt', 'grass'\)"),
        ({"mine": 3}, ValueError, "classifier 'mine' is int 3; give a shipped name"),
        ({"mine": str(tmp_path / "nope.pt")}, FileNotFoundError, "'mine' is '.*nope.pt': .* and no checkpoint file"),
        (["mine"], ValueError, "classifiers must map names to classifiers"),
    )
    for classifiers, error, message in cases:
        with pytest.raises(error, match=message):
            evaluate_agent("slow", episodes=1, grid="clean", course=short_course, classifiers=classifiers)


USER_MODULE = '''
import numpy as np

from terrain_gym.terrains import TERRAIN_NAMES

THRESHOLD = 0.5


class Fixed:
    classes = TERRAIN_NAMES

    def __call__(self, clip):
        return np.full(len(TERRAIN_NAMES), 1 / len(TERRAIN_NAMES))


def make():
    return Fixed()


fixed = Fixed()  # an instance: not offered as a factory (nor np, imported)
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """``user_clf_module`` on the Python path, as a researcher's own module would be."""
    folder = tmp_path / "userpkg"
    folder.mkdir()
    (folder / "user_clf_module.py").write_text(USER_MODULE)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.delitem(sys.modules, "user_clf_module", raising=False)  # and forgotten after the test
    return "user_clf_module"


def test_the_cli_takes_a_factory_by_module_and_attribute(short_course, user_module, tmp_path, capsys):
    out = tmp_path / "eval.json"
    code = main(["evaluate-agent", "--policy", "slow", "--episodes", "1", "--grid", "clean", "--course", short_course,
                 "--classifier", f"mine={user_module}:make", "--classifier", "clean=clean", "--json", str(out)])
    assert code == 0
    captured = capsys.readouterr()
    assert "2/2" in captured.err  # the progress bar counts the grid of these classifiers
    table = [line.split()[0] for line in captured.out.splitlines()[2:4]]
    assert table == ["mine/clean", "clean/clean"]  # in the order given (the JSON sorts its keys)
    result = json.loads(out.read_text())
    assert sorted(result["conditions"]) == ["clean/clean", "mine/clean"]
    assert result["classifiers"] == {"mine": f"{user_module}:make", "clean": "clean"}
    # A uniform belief is never correct (a tie), whatever the terrain.
    assert result["conditions"]["mine/clean"]["belief_accuracy"] == 0.0
    # --conditions selects among the new names.
    code = main(["evaluate-agent", "--policy", "slow", "--episodes", "1", "--grid", "quick", "--course", short_course,
                 "--classifier", f"mine={user_module}:Fixed", "--conditions", "mine/clean", "--json", str(out),
                 "--quiet"])
    assert code == 0 and list(json.loads(out.read_text())["conditions"]) == ["mine/clean"]


def test_bad_classifier_specs_are_named_by_the_cli(short_course, user_module, tmp_path, capsys):
    base = ["evaluate-agent", "--policy", "slow", "--episodes", "1", "--grid", "clean", "--course", short_course,
            "--quiet"]
    for specs, message in (
        (["mine=no_such_module_xyz:make"], r"mine=no_such_module_xyz:make: no module .* Python path; .*PYTHONPATH=\."),
        ([f"mine={user_module}:nope"], r"'user_clf_module' has no attribute 'nope'; .* e.g. one of: Fixed, make$"),
        ([f"mine={user_module}:Fixed.nope"], r"'user_clf_module.Fixed' has no attribute 'nope'"),
        ([f"mine={user_module}:THRESHOLD"], r"'user_clf_module:THRESHOLD' is float '0.5', not a callable"),
        (["mine"], r"--classifier 'mine' is not NAME=SPEC"),
        (["mine="], r"--classifier 'mine=' is not NAME=SPEC"),
        (["a/b=clean"], r"classifier name 'a/b' cannot name conditions"),
        (["mine=clean", "mine=noise-aware"], r"the name 'mine' is given twice"),
        ([f"mine={tmp_path / 'nope.pt'}"], r"classifier 'mine' is '.*nope.pt': no shipped classifier"),
        (["mine=nope"], r"classifier 'mine' is 'nope': no shipped classifier .* module:attribute"),
    ):
        args = [a for spec in specs for a in ("--classifier", spec)]
        assert main([*base, *args]) == 2, specs
        assert re.search(message, capsys.readouterr().err), specs


def test_the_robustness_figure_draws_every_classifier(tmp_path, monkeypatch):
    from terrain_gym import plots

    figures = []
    save = plots.save_figure

    def keep(fig, path):
        figures.append([[(tuple(line.get_xdata()), line.get_color(), line.get_marker()) for line in ax.get_lines()]
                        for ax in fig.axes])
        legend = fig.axes[1].get_legend()
        figures[-1].append([t.get_text() for t in legend.get_texts()] if legend else [])
        save(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    row = {"return": 1.0, "belief_accuracy": 0.9}

    def rows(clf, named=True):
        return {f"{clf}/{what}": {**row, **({"classifier": clf} if named else {})}
                for what in ("clean", "street@0dB", "street@-10dB", "clean/phone")}

    # Only the user's classifier: drawn (the styles were keyed by the shipped names, which dropped it).
    assert robustness_figure({"policy": "slow", "conditions": rows("mine")}, tmp_path / "mine.png") == \
        {"curves": 1, "phone": 1}
    assert figures[-1][-1] == ["mine classifier"]
    # Beside the shipped ones, in the order of first appearance; a row without "classifier" goes by its name.
    conditions = {**rows("clean"), **rows("mine"), **rows("theirs", named=False), **rows("mic-robust")}
    drawn = robustness_figure({"policy": "slow", "episodes": 1, "conditions": conditions}, tmp_path / "all.png")
    assert drawn == {"curves": 4, "phone": 4}
    assert figures[-1][-1] == ["clean classifier", "mine classifier", "theirs classifier", "mic-robust classifier"]
    # A classifier run clean only (the reference) is drawn beside one run under noise (0.21.0 left it out).
    robustness_figure({"policy": "slow", "conditions": {"clean/clean": row, "noise-aware/clean": row,
                                                        "noise-aware/street@0dB": row}}, tmp_path / "ref.png")
    assert figures[-1][-1] == ["clean classifier", "noise-aware classifier"]
    assert sorted(m for xs, colour, m in figures[-1][0] if colour == "black" and xs == (0,)) == ["o", "s"]
    robustness_figure({"policy": "slow", "conditions": conditions}, tmp_path / "all.png")
    phone_x = 5
    phones = [(xs, m) for xs, colour, m in figures[-1][0] if colour == "black" and xs[0] > 1]
    assert {m for _, m in phones} == {"o", "^", "D", "v"}  # a marker each: the shipped keep theirs, the others new
    offsets = sorted(xs[0] - phone_x for xs, _ in phones)
    assert len(set(offsets)) == 4 and all(abs(o) < 0.4 for o in offsets)  # side by side, within the phone column
    # The clean point: once per classifier, black (no noise); it took the last category's colour before 0.20.0.
    cleans = [(colour, m) for xs, colour, m in figures[-1][0] if xs == (0,) and m not in ("None", "")]
    assert sorted(m for _, m in cleans) == sorted(["o", "^", "D", "v"]) and {c for c, _ in cleans} == {"black"}
    # The shipped three alone: their phone points where they always were.
    shipped = {**rows("clean"), **rows("noise-aware"), **rows("mic-robust")}
    robustness_figure({"policy": "slow", "conditions": shipped}, tmp_path / "shipped.png")
    offsets = sorted(xs[0] - phone_x for xs, colour, _ in figures[-1][0] if colour == "black" and xs[0] > 1)
    assert offsets == pytest.approx([-0.15, 0.0, 0.15])
    assert (tmp_path / "all.png").stat().st_size > 1000
