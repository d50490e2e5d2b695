"""The FMU of the SMC controller: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class ControllerSMC(ComponentSlave):
    COMPONENT = "controller_smc"
    PRESET = "mares"
