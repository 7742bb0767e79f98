"""Scenario catalogue and its file schema.

Belongs here: scenario and sweep files (TOML) describing road, route
segments and their surfaces, speed profile, traffic, driver, controller,
duration and seed; the surface table (dry asphalt, wet, snow, ice, …) with
sources; and the pydantic schema that validates them on load.
"""
