"""uvms-cosim reference FMU (template).

`uvms-cosim build` copies this file once per preset under a unique module and class name
(FMI model identifier), e.g. `uvms_reference_mares_0_1_0`, with PRESET set; all the work is
done by the core component `uvms.components.Reference` through `uvms_fmi.slave`.
"""

from uvms_fmi.slave import ComponentSlave


class Reference(ComponentSlave):
    COMPONENT = "reference"
    PRESET = "mares"
