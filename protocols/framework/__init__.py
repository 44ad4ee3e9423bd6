"""The run machinery: scenes and their schema, the registry of protocols, the runner, its run folders,
outputs, series of rates and the cost model. It imports no physics protocol at module level (the
registry imports one when a scene names its kind)."""
