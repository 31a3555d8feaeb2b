"""Virtual studies: cohorts of simulated learners, the paper scenarios and experiments."""
