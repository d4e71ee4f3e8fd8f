# A GitHub Actions job that checks your scenarios and keeps the verdicts and figures.
# Copy into .github/workflows/ of your project; `my-scenarios/` holds your .toml files.
name: drive scenarios
on: [push, pull_request]
jobs:
  check:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.12"
      - name: Install drive-fmus
        run: pip install "drive-fmus @ git+https://github.com/OWNER/drive-fmus"   # or a path / wheel
      - name: Check the scenarios
        run: >
          python -m scenarios check paper tracking
          --file my-scenarios/paper-other-gains.toml
          --out check-results --junit check-results/junit.xml --json check-results/summary.json
      - name: Keep the verdicts and figures
        if: always()                     # also when a criterion failed
        uses: actions/upload-artifact@v4
        with:
          name: drive-scenarios
          path: |
            check-results/junit.xml
            check-results/summary.json
            check-results/**/*.png
            check-results/**/*_metrics.json
      - name: Show the verdicts in the run's summary
        if: always()
        uses: mikepenz/action-junit-report@v4
        with:
          report_paths: check-results/junit.xml
