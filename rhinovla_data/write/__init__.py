"""The write path: source episodes into slot space, through one conversion loop, into LeRobot v3.0."""
