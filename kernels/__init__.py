"""Warp kernels of warpdem: contact detection, contact law, walls, integration, platen control.

Only kernels and the device functions they call live here; host-side orchestration is in
``warpdem``. Every kernel groups its parameters under ``# Model:`` (static between breakage
checks), ``# Data in:`` and ``# Data out:`` comments, in the manner of MuJoCo Warp.
"""
