# no split: every axis takes `grid` points unless model.axes.<axis>.n is set
