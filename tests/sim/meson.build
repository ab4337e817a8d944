# tests for sim/ (owner: sim)
