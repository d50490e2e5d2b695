"""uvms_fmi: the thin FMI layer shared by every uvms-cosim FMU (bundled into each FMU).

``table`` turns a core component into a list of FMI scalar variables (no pythonfmu import,
so the build can use it too); ``slave`` is the pythonfmu slave that drives a component.
"""
