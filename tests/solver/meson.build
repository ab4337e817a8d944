# tests for solver/ (owner: solver)
