"""Evaluation: synthetic sequences with ground truth (``synth``), metrics (``metrics``), and the
benchmarks: ``mfpm_bench`` (``plan`` -> ``run`` -> ``score`` -> ``report``/``plots``, entry point
``cli``), the node's throughput (``node_bench``) and the fitter's latency (``fit_timing``)."""
