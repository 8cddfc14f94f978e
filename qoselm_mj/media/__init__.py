"""Pictures: off-screen frame rendering, run replays, videos, the HTML report and
MuJoCo's interactive viewer.  Reads run directories; never imports experiments."""
