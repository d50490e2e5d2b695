"""The FMU of the disturbance generator: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class Disturbance(ComponentSlave):
    COMPONENT = "disturbance"
    PRESET = "mares"
