"""The FMU of the FBL controller: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class ControllerFBL(ComponentSlave):
    COMPONENT = "controller_fbl"
    PRESET = "mares"
