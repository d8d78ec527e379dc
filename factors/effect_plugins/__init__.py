"""Effects written as plugins: one module each, defining ``EFFECT`` (a factors.effects.Effect), listed by
name in factors/effects.py ``PLUGINS``. docs/adding_an_effect.md walks through ``radial_k3``."""
