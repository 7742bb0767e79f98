"""The SBW haptic stack: physics and controller, one module per concept.

Floors (each imports only from the floors below it): ``plant``, ``sensors`` and
``steering_model`` hold the per-sample math as plain numba-compilable
functions; ``passivity``, ``energy`` and ``fitting`` analyse it; ``handwheel``
runs the 1 kHz loop and turns a run into a table.  Nothing here imports an
environment, a driver, a scenario or a report.
"""
