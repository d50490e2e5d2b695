"""uvms-cosim plant FMU (template).

`uvms-cosim build` copies this file once per preset under a unique module and class name
(FMI model identifier), e.g. `uvms_plant_mares_0_1_0`, with PRESET set; all the work is
done by the core component `uvms.components.Plant` through `uvms_fmi.slave`.
"""

from uvms_fmi.slave import ComponentSlave


class PlantUvms(ComponentSlave):
    COMPONENT = "plant"
    PRESET = "mares"
