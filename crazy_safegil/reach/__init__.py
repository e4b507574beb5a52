"""Grid and neural Hamilton-Jacobi reachability."""
