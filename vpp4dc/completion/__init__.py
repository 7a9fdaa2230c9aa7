"""Completion: the VPP [`Pipeline`][vpp4dc.completion.pipeline.Pipeline], fusion with the
interpolated hints (``fusion``) and the interpolation baselines (``baselines``, ``ip_basic``)."""
