# No logger.
type: none
