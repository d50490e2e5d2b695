"""uvms-cosim SMC controller FMU (template).

`uvms-cosim build` copies this file once per preset under a unique module and class name
(FMI model identifier), e.g. `uvms_controller_smc_mares_0_1_0`, with PRESET set; all the
work is done by the core component `uvms.components.ControllerSMC` (control law in
`uvms.control.smc`) through `uvms_fmi.slave`.
"""

from uvms_fmi.slave import ComponentSlave


class ControllerSMC(ComponentSlave):
    COMPONENT = "controller_smc"
    PRESET = "mares"
