"""DEEP Robotics J60 joint motors on CAN (standalone joints)."""
