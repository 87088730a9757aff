"""The DP3 policy stage: a 3D Diffusion Policy trained on DP3 zarr stores, and run as a controller.

Read in this order: ``config`` (what a policy is), ``dataset`` and ``normalizer`` (what it learns
from), ``encoder``, ``unet`` and ``model`` (the network and its noise schedule), ``train`` with
``ema`` and ``checkpoint`` (how it is trained and saved), ``inference`` (``Policy.load``, ``reset``,
``act``), ``offline_eval`` and ``synthetic`` (how it is checked without a simulator). See docs/policy.md.
"""
