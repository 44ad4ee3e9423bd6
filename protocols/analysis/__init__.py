"""``jamjax analyze``: the numbers of one run, of a rate series and the figures."""
