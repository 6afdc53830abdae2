"""The pilot's view: the operator web page, its feed, BlueOS/Cockpit integration (docs/operator.md)."""
