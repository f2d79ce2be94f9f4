"""Training, export and evaluation of the PointNet++ handle segmenter.

- :mod:`pointgrasp.train.data`: per-object clouds with part labels from
  synthetic scenes run through the real pipeline (numpy; needs the synth
  package and the YCB meshes);
- :mod:`pointgrasp.train.model`, :mod:`pointgrasp.train.trainer`: the network
  and its training loop (PyTorch, the optional ``pointgrasp[train]`` extra);
- :mod:`pointgrasp.train.export`: hand-built ONNX graph + parity check;
- :mod:`pointgrasp.train.evaluate`: Table I style metrics (ONNX Runtime only);
- :mod:`pointgrasp.train.cli`: ``pointgrasp train``.

Importing this package does not import PyTorch.
"""
