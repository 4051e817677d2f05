"""Studies built from experiments: batches, sweeps, comparisons, the paper's reproduction."""
