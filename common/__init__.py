"""What several processes share: the run's settings (``config``), the controller registry
(``control``), the robot (``model``), references, the bus, the recording format and the
process plumbing.

Conventions used everywhere in this project:

* Inertial frame NED (x north, y east, z down); body frame x forward, y starboard, z down.
* State ``x = [eta, nu]`` with ``eta = [x, y, z, phi, theta, psi]`` (m, rad) and
  ``nu = [u, v, w, p, q, r]`` (m/s, rad/s, body frame).
* Generalised force ``tau = [X, Y, Z, K, M, N]`` (N, N·m, body frame). The robot has no sway
  actuator, so the controllers decide the five *actuated* components ``[X, Z, K, M, N]``.
"""
