"""Control: the baselines a practitioner would use instead of the ensemble, and closed-form target planning."""
