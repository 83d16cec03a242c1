"""Running plans on robots: robot agents, the attention arbiter, the controller, transports."""
