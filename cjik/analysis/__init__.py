"""Analysis of the constrained Jacobian J_r: rank, conditioning, batch evaluation."""
