"""Driver agents that apply torque to the hand wheel.

Belongs here: one small driver interface (``reset(seed)``,
``act(obs, info) -> torque in N·m``) and its implementations — scripted
(weave, transition ramp, hands-off release, torque step, lane change),
model-based (path-following preview with a neuromuscular arm) and learned
(adapters for callables, Stable-Baselines3 and PyTorch policies).
"""
