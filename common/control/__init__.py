"""What every controller shares: MPC settings and weights, and the controller registry."""
