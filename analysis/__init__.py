"""Offline analysis: no FMU is touched here, and this is the only package that imports
python-control. ``l1_norm``: the certified L1 norm of an LTI system and the LTI pieces of the
L1 design condition; ``l1_check``: the condition of a parameter set or a scenario."""

#: states sampled for the Lipschitz estimate L of `uvms-cosim l1-check` (its default)
L_SAMPLES = 200
