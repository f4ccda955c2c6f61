# No temporal filtering: every query frame is localized on its own.
enabled: false
