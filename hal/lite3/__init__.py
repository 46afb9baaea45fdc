"""The Lite3 Motion SDK: wire format (pure packing) and the UDP joint bus."""
