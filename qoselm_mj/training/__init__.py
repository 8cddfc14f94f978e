"""Training: run directories (locked, no pickle), the training loop and `evaluate`, the
records a run keeps (provenance, trace digests, TensorBoard logs).  Imports the world and
the learners, never media or experiments."""
