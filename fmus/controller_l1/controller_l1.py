"""The FMU of the L1 controller: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class ControllerL1(ComponentSlave):
    COMPONENT = "controller_l1"
    PRESET = "mares"
