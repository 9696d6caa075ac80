"""The Examples of the main public docstrings run, and their printed results hold.

Each public entry point a reader starts from (Body.from_anthropometrics, DIP, ClosedLoop,
Gains.default_for, stepped, simulate, read_trial / write_trial, relative_phase,
transition_frequency) shows a short session in its docstring; this runs every ``>>>`` line of the
modules below with doctest, so an example that no longer gives what it prints fails the suite.
dipfit.fit has none: a fit takes minutes.
"""

import doctest
import importlib

import pytest

MODULES = ["dipfit.anthropometrics", "dipfit.model", "dipfit.controller.loop", "dipfit.controller.gains",
           "dipfit.protocols", "dipfit.simulation", "dipfit.io.trial", "dipfit.metrics", "dipfit.noise",
           "dipfit.ensemble"]

#: The entry points that must carry an example (by qualified name in their module).
REQUIRED = {"dipfit.anthropometrics": ["Body.from_anthropometrics"], "dipfit.model": ["DIP"],
            "dipfit.controller.loop": ["ClosedLoop"], "dipfit.controller.gains": ["Gains.default_for"],
            "dipfit.protocols": ["stepped"], "dipfit.simulation": ["simulate"], "dipfit.io.trial": ["read_trial"],
            "dipfit.metrics": ["relative_phase", "transition_frequency"], "dipfit.noise": ["MotorNoise"],
            "dipfit.ensemble": ["simulate_ensemble"]}

FLAGS = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS


def examples(module_name):
    module = importlib.import_module(module_name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    return [test for test in finder.find(module, module_name) if test.examples]


@pytest.mark.parametrize("module_name", MODULES)
def test_the_main_entry_points_carry_an_example(module_name):
    names = {test.name.removeprefix(module_name + ".") for test in examples(module_name)}
    missing = [name for name in REQUIRED[module_name] if name not in names]
    assert not missing, f"{module_name}: no Examples in {missing}"


@pytest.mark.parametrize("module_name", MODULES)
def test_docstring_examples_give_what_they_print(module_name):
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    report = []  # doctest's own account of each failure: the example, what it expected, what it got
    for test in examples(module_name):
        runner.run(test, out=report.append)
    assert runner.summarize(verbose=False).failed == 0, "".join(report)
