"""Command-line tools: ``mfpm_fit`` (OpenPose JSON frames in, fits out; ``fit``) and the demo
(``demo``)."""
