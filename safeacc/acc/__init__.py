"""The driver-facing ACC (issue 14): ISO 15622's state machine, the driver's references
and comfort limits, on top of the proved Hybrid Controller.

* the ``[acc]`` settings are plain configuration data, in the core:
  :mod:`safeacc.core.acc_config`;
* :mod:`safeacc.acc.machine`: the state machine (off, standby, active, override);
* :mod:`safeacc.acc.layer`: the references, comfort limits, hysteresis and the request
  selection around :func:`safeacc.core.hybrid.decide`;
* :mod:`safeacc.acc.controller`: the ACC with a scripted driver for the simulator;
* :mod:`safeacc.acc.batch`: the same for a batch of scenarios (the batched simulator);
* :mod:`safeacc.acc.comfort`: the comfort figures of a run.

Nothing is imported here: the modules import from the module that defines a name.
"""
