# Sourced by the benchmark scripts: the paper-scale simulated session in $OUT (75 episodes, 25 per task, seeds
# 0-24), labelled and built 60:9:6 into $OUT/DS, unless $OUT/DS already exists. Needs OUT and M set.
# At toy size (the suite): EPISODES per task, RECORD_ARGS (e.g. --max-duration 3), BUILD_ARGS (--include-timeout).
if [ ! -d "$OUT/DS" ]; then
  for task in A B C; do
    $M record --backend sim --task $task --episodes "${EPISODES:-25}" --seed 0 --out "$OUT/RAW" ${RECORD_ARGS:-} > /dev/null
  done
  $M label-phases "$OUT/RAW" --json > "$OUT/labels.json"
  $M build-dataset "$OUT/RAW" --out "$OUT/DS" --json ${BUILD_ARGS:-} > "$OUT/build.json"
fi
