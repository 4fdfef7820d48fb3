set -u
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target .site .whl/*.whl
export PYTHONPATH=$PWD/.site:$PWD
echo "$(date +%T) check_fused"
timeout 420 python3 -u experiments/check_fused.py --batch 4096 --out "$OUT/check_fused.json" 2>&1 | grep -v -i warn | tail -12
echo "$(date +%T) done"
