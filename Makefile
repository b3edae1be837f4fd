# Conveniences; the scripts do the work (and need no make).
.PHONY: demo test setup clean
demo:
	bash scripts/demo.sh
test:
	bash scripts/test.sh
setup:
	bash scripts/bootstrap.sh
clean:
	rm -rf out
