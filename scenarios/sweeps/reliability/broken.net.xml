<net><edge id='x'/></net>
