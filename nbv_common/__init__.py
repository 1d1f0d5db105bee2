"""What every part shares: the cell description, parameter declaration, QoS profiles."""
