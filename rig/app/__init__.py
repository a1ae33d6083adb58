"""The application: the bench config, one run inside the safety net, the campaign, the
simulated drive embedded on a virtual bus, offline re-identification, reports, Rerun."""
