"""The robot profile and typed YAML loading: every robot number, validated, errors naming file and field."""
