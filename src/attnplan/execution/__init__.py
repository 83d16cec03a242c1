"""Running plans on robots: robot agents, the attention arbiter, the controller, the links to
the robots' processes (protocol, authentication, sessions, links), the simulation and the
operator console."""
