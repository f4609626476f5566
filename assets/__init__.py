"""Data shipped with wvc-sim: presets (``presets/*.toml``), delay traces (``delay_traces/*.csv``) and lessons
(``lessons/*.toml``). Installed as ``wvc_sim.assets``; read it through ``wvc_sim.resources``."""
