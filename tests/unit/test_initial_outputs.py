"""``Component.INITIAL_OUTPUTS_READ_INPUTS`` says whether ``initialize`` computes the
outputs from the inputs set before it: the build lists the inputs among the FMU's
InitialUnknowns dependencies exactly then, so the declaration must match the behaviour."""

import numpy as np
import pytest

from uvms.components import COMPONENTS


@pytest.mark.parametrize("preset", ["mares", "jason_puma"])
@pytest.mark.parametrize("kind", sorted(COMPONENTS))
def test_the_declaration_matches_what_initialize_reads(kind, preset):
    rng = np.random.default_rng(7)
    outs = []
    for inputs in ("zero", "random"):
        c = COMPONENTS[kind](preset)
        if inputs == "random":
            c.signal_block[:c.n_input_values] = rng.uniform(-0.3, 0.3, c.n_input_values)
        c.initialize(0.0)
        outs.append(c.signal_block[c.n_input_values:].copy())
    reads = not np.array_equal(outs[0], outs[1])
    assert reads == COMPONENTS[kind].INITIAL_OUTPUTS_READ_INPUTS, (kind, reads)
