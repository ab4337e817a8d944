# tests for patterns/
