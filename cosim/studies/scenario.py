"""Constants of the HFV scenario that the studies share (one place for each).

The paper's closed loop itself (initial state, commands, gains) lives in the FMUs' parameters and
the shipped ``SystemStructure.ssd``; these are the study-side conventions around it.
"""

#: the GNDSC designs: ``gndsc.design`` value of each (Example 1: indirect, Example 2: direct)
DESIGNS = {"indirect": 1, "direct": 2}

#: column: (lowest, highest) allowed over a run; outside = the run is not bounded
STATE_BOUNDS = {"plant.V": (6000.0, 10000.0), "plant.h": (80000.0, 95000.0),
                "plant.alpha": (-0.5, 0.5), "plant.gamma": (-0.3, 0.3), "plant.q": (-2.0, 2.0)}

#: s, start of the "settled" window of the t >= SETTLE errors
SETTLE = 30.0

#: "m back at 1" (the paper's "m1 and m3 achieve one"): m >= BACK_AT_ONE from then on to the end
BACK_AT_ONE = 0.999


#: ``practical=True`` / ``hfv-cosim run --practical``: the GNDSC's practical set (``variant = 1``),
#: the PID limited to Phi <= 1.0 with anti-windup and the plant's actuator limits on (beyond the
#: paper; README, "Beyond the paper").
PRACTICAL_SETTINGS = {"gndsc.variant": 1, "pid.limits": True, "pid.Phi_max": 1.0, "plant.limits": True}
