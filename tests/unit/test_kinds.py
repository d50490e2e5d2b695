"""The table of kinds (uvms/kinds.py) is the one list: every other list of kinds is derived
from it, and each entry resolves to what it names."""

import ast
import inspect

import numpy as np
import pytest

from orchestrator import build, plots, scenario, sections
from uvms import _cfuncs, kinds, steps
from uvms.components import COMPONENTS
from uvms.kinds import KINDS


def test_every_list_of_kinds_is_the_table():
    assert list(COMPONENTS) == list(KINDS)
    assert list(steps.ARGS) == list(KINDS)
    assert build.KINDS == tuple(KINDS)
    assert scenario.LAWS == {"fbl": "controller_fbl", "smc": "controller_smc",
                             "l1": "controller_l1", "pid": "controller_pid"}
    assert plots.LAW_TITLES == {"fbl": "FBL", "smc": "SMC", "l1": "L1", "pid": "PID"}
    assert set(sections.COMPONENTS) == set(KINDS)


@pytest.mark.parametrize("kind", list(KINDS))
def test_each_entry_resolves_to_a_component_of_its_kind_with_its_step(kind):
    k = KINDS[kind]
    cls = kinds.component_class(kind)
    assert cls.kind == kind
    assert callable(kinds.step_function(kind))
    # the step's argument table is the one the component packs
    c = cls("mares")
    c.initialize(0.0)
    assert len(c._kernel_arrays()) == len(k.args) == len(steps.ARGS[kind])
    assert c._step_fn is kinds.step_function(kind)


def test_kinds_sharing_a_step_share_one_c_entry():
    assert KINDS["delay_sensor"].entry == KINDS["delay_actuator"].entry
    # not compiled here (a second each); the maker exists and is the one the table names
    assert kinds.resolve("delay_sensor", "entry") is _cfuncs.delay


@pytest.mark.parametrize("kind", ["plant", "controller_l1"])
def test_the_slave_source_names_its_component_and_the_model_identifier(kind):
    src = kinds.slave_source(kind, "jason_puma")
    tree = ast.parse(src)
    (cls,) = [n for n in tree.body if isinstance(n, ast.ClassDef)]
    assert cls.name == build.model_identifier(kind, "jason_puma") \
        == f"uvms_{kind}_jason_puma_0_1_0"
    assigned = {t.targets[0].id: t.value.value for t in cls.body if isinstance(t, ast.Assign)}
    assert assigned == {"COMPONENT": kind, "PRESET": "jason_puma"}
    # only the FMI layer is imported (the build renames it to the bundle's)
    imports = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert [(n.module, [a.name for a in n.names]) for n in imports] == \
        [("uvms_fmi.slave", ["ComponentSlave"])]


def test_the_table_imports_nothing_of_the_core():
    """So that every module (steps, component, build) can import it without a cycle."""
    tree = ast.parse(inspect.getsource(kinds))
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert all(isinstance(n, ast.Import) or n.level == 0 for n in top), \
        [ast.dump(n) for n in top]


def test_the_warm_up_sets_are_parameters_of_their_kind():
    """The build's warm-up (orchestrator/_build_worker.py) sets these; a typo would fail
    the build, so check them here first."""
    for kind, k in KINDS.items():
        c = COMPONENTS[kind]("mares")
        for params in k.warm_up:
            c.set_parameters(params)
            c.initialize(0.0)
            assert np.all(np.isfinite(c.signal_block))
