"""Feel and convergence metrics as pure functions on time histories.

:mod:`sbw_eval.metrics.feel` scores the hand-wheel feel of a weave or a
transition ramp (torque at 0 deg, torque gradient, hysteresis, steering
sensitivity, high-frequency torque content); :mod:`sbw_eval.metrics.convergence`
scores an estimator against the true value (time to enter and stay within a
band, RMSE, bias, final error).  Inputs are NumPy arrays in SI units; every
function validates its arguments through :mod:`sbw_eval.validation`.
"""
