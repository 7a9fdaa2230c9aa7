"""Training data: procedural scenes (``synthetic``), stereo sets with ground truth
(``stereo_datasets``) and the VPP training samples made from them (``augmentation``). Used by
``vpp4dc train`` in the torch plugin; nothing at run time needs it."""
