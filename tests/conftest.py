"""Test session set-up: MuJoCo renders off-screen through EGL in every test process (as the commands do)."""

import os

# MuJoCo picks its GL backend when first imported, whichever test imports it first.
os.environ.setdefault("MUJOCO_GL", "egl")
