"""The FlowSSC trainer: coarse predictor, VecSet VAE and Shortcut DiT on a SemanticKITTI-layout root.

`python -m flowssc_ref.train STAGE --config CONFIG --data ROOT --out RUN_DIR`; see cli.py and
reference/README.md ("Training").
"""
