"""The state and disturbance estimator process (role ``estimator``)."""
