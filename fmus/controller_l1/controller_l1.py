"""uvms-cosim L1 controller FMU (template).

`uvms-cosim build` copies this file once per preset under a unique module and class name
(FMI model identifier), e.g. `uvms_controller_l1_mares_0_1_0`, with PRESET set; all the
work is done by the core component `uvms.components.ControllerL1` (control law in
`uvms.control.l1`) through `uvms_fmi.slave`.
"""

from uvms_fmi.slave import ComponentSlave


class ControllerL1(ComponentSlave):
    COMPONENT = "controller_l1"
    PRESET = "mares"
