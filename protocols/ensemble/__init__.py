"""``jamjax ensemble``: many samples of a scene run as tasks in parallel and gathered into one run
folder."""
