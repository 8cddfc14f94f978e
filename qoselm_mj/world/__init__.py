"""The world: the robot and its rangefinders, scenario files (loading, checking, generating,
editing), the shortest-path reference, the paper's reward and the dm_control task with its
Gymnasium face.  Imports nothing from the layers after it (learn, training, media,
experiments)."""
