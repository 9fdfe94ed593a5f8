"""Stage 1: control contraction metrics by sum-of-squares programming."""
