"""Package data: the shipped pretrained planners (``NAME.npz`` + ``NAME.json``), read by
:mod:`jgppn.weights`."""
