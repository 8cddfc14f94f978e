"""Experiments: the paper's reproduction and its REPORT.md, the ablations, parameter
sweeps on local processes or Ray, the DQN baseline and the benchmarks."""
