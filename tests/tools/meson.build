# tests for tools/ (owner: tools)
