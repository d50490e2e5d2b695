"""The FMU of the reference generator: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class Reference(ComponentSlave):
    COMPONENT = "reference"
    PRESET = "mares"
