"""The cross-embodiment simulated pretraining corpus (see docs/corpus.md).

- :mod:`.embodiments`: FR3, UR5e-like, small 5-DoF, bimanual pair, human-hand stand-in.
- :mod:`.config`: weights, resolutions, presets; :mod:`.generate`: plan + parallel, resumable writer.
- :mod:`.summary`: counts by embodiment / camera / task; :mod:`.checks`: held-out layout checks.
- :mod:`.split`: the human -> robot split (the command: ``tracegen.commands.corpus``).
"""
