"""The Rerun recording's file name and the viewer's loopback ports: what the CLI's help
names without importing the Rerun SDK."""

RRD_FILE = "campaign.rrd"
VIEWER_PORT = 9876
WEB_VIEWER_PORT = 9090
