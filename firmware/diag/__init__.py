"""Every ECU's diagnostics (UDS over ISO-TP, fault memory, NVM): ``stack.DiagnosticStack``."""
