# tests for core/ (owner: core)
