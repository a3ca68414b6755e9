# The two set-up commands of the README, and the checks CI runs.
#   make demo   the main job: the end-to-end demo on a bundled scene (no hardware)
#   make test   the whole test suite
BUILD ?= build
ASAN_BUILD ?= build-asan
JOBS ?= $(shell nproc)

.PHONY: deps build demo test test-sanitize power-cut real-scan-check bench format clean

deps:
	bash deploy/install-deps.sh

build: deps
	cmake -S . -B $(BUILD) -G Ninja -DCMAKE_BUILD_TYPE=Release
	cmake --build $(BUILD) -j $(JOBS)

demo: build
	$(BUILD)/cli/ngpmpc demo --out out/demo

test: build
	cd $(BUILD) && ctest --output-on-failure -j $(JOBS) --timeout 900

# The suite again under AddressSanitizer and UndefinedBehaviorSanitizer.
test-sanitize: deps
	cmake -S . -B $(ASAN_BUILD) -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DNGPMPC_SANITIZE=ON \
	  -DNGPMPC_BUILD_BENCH=OFF
	cmake --build $(ASAN_BUILD) -j $(JOBS)
	cd $(ASAN_BUILD) && ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 \
	  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	  ctest --output-on-failure -j $(JOBS) --timeout 1800

# Power loss under QEMU: 20 cuts mid-upload, 0 acknowledged frames lost (about 10 minutes); then
# the same with one fsync removed, which must lose frames (docs/BENCHMARKS.md).
CUTS ?= 20
power-cut: build
	tests/kernel/run_power_cut.sh $(BUILD)/power-cut $(CURDIR) $(BUILD)/tests/power_cut_client $(CUTS)
	! tests/kernel/run_power_cut.sh $(BUILD)/power-cut $(CURDIR) $(BUILD)/tests/power_cut_client \
	  $(CUTS) --skip-file-fsync

# The real-scan path with nothing from the arm: a board scene rendered, posed by COLMAP in the
# board's frame, reconstructed, scored against the paper's row (about 15 minutes;
# tests/real_scan_test.cpp; NGPMPC_REAL_SCAN_SCENE=scene.json for another scene with a board).
real-scan-check: build
	$(BUILD)/tests/real_scan_test

bench: build
	$(BUILD)/bench/gt_esdf_bench
	$(BUILD)/bench/render_bench

format:
	clang-format -i $$(git ls-files '*.cpp' '*.h')

clean:
	rm -rf $(BUILD) $(ASAN_BUILD) out
