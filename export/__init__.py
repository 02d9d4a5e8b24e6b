"""The policy compiler: a trained checkpoint -> quantized tensors -> C data, ONNX, manifest; verify.

Layering: export reads trainer (checkpoints, the contract, the actor) and hil_sim (rollouts for
calibration and the closed-loop check); nothing in trainer or hil_sim imports export.  The C it
verifies is hand-written in firmware/core; export generates data and configuration only.
"""
