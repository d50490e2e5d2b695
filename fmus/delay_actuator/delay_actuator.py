"""The FMU of the actuator transport delay: a template that `uvms-cosim build` copies per preset
(how: uvms_fmi.slave)."""

from uvms_fmi.slave import ComponentSlave


class DelayActuator(ComponentSlave):
    COMPONENT = "delay_actuator"
    PRESET = "mares"
