"""The FMU of the sensor transport delay: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class DelaySensor(ComponentSlave):
    COMPONENT = "delay_sensor"
    PRESET = "mares"
