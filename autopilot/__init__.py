"""The quadplane PID autopilot: control cores (pure numpy), flight modes,
parameters, and the autopilot process. Stands on ``sil`` (and uses the
test signals of ``sysid.signals``)."""
