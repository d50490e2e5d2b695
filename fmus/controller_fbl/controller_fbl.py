"""uvms-cosim FBL controller FMU (template).

`uvms-cosim build` copies this file once per preset under a unique module and class name
(FMI model identifier), e.g. `uvms_controller_fbl_mares_0_1_0`, with PRESET set; all the
work is done by the core component `uvms.components.ControllerFBL` (control law in
`uvms.control.fbl`) through `uvms_fmi.slave`.
"""

from uvms_fmi.slave import ComponentSlave


class ControllerFBL(ComponentSlave):
    COMPONENT = "controller_fbl"
    PRESET = "mares"
