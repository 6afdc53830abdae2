"""Video uplink: rate policy and ledger, ring buffer of encoded frames, RTP out, event clips."""
