# solver/: basis learning, merge, projection, metrics
