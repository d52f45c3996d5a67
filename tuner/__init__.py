"""PID tuning: closed-loop step simulation around identified models, step
metrics, cost, differential evolution, SIL validation and gain push.
Stands on ``autopilot`` and ``sysid``."""
