"""The driver-facing ACC (issue 14): ISO 15622's state machine, the driver's references
and comfort limits, on top of the proved Hybrid Controller.

* :mod:`safeacc.acc.config`: the ``[acc]`` settings;
* :mod:`safeacc.acc.machine`: the state machine (off, standby, active, override);
* :mod:`safeacc.acc.layer`: the references, comfort limits, hysteresis and the request
  selection around :func:`safeacc.core.hybrid.decide`;
* :mod:`safeacc.acc.controller`: the ACC with a scripted driver for the simulator;
* :mod:`safeacc.acc.comfort`: the comfort figures of a run.

Nothing is imported here, so that :mod:`safeacc.core.config` can import
:mod:`safeacc.acc.config` without a cycle.
"""
