"""The FMU of the plant: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class PlantUvms(ComponentSlave):
    COMPONENT = "plant"
    PRESET = "mares"
