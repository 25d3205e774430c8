//! Plots for reports, as SVG text (plotters' SVG backend only: no font
//! files are loaded, text is left for the viewer to render). Output is a
//! function of the data alone, so a cached stage's plot is reproducible.

use plotters::prelude::*;

/// Equal-width bins over `[min, max]` of `values`: `(lo, hi, count)`. The
/// bin count is `ceil(sqrt(n))` clamped to `[5, 30]`; a sample with one
/// distinct value gets a unit-wide range around it.
pub fn bins(values: &[f64]) -> Vec<(f64, f64, u32)> {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return Vec::new();
    }
    let mut lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let mut hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if hi - lo <= f64::EPSILON * lo.abs().max(1.0) {
        lo -= 0.5;
        hi += 0.5;
    }
    let k = ((finite.len() as f64).sqrt().ceil() as usize).clamp(5, 30);
    let width = (hi - lo) / k as f64;
    let mut counts = vec![0u32; k];
    for v in &finite {
        let i = (((v - lo) / width) as usize).min(k - 1);
        counts[i] += 1;
    }
    counts
        .into_iter()
        .enumerate()
        .map(|(i, c)| (lo + width * i as f64, lo + width * (i + 1) as f64, c))
        .collect()
}

/// A histogram of `values` with a vertical line at `mark` (e.g. the mean),
/// as an SVG document.
pub fn histogram_svg(
    values: &[f64],
    mark: Option<f64>,
    title: &str,
    x_label: &str,
) -> Result<String, String> {
    let bins = bins(values);
    let (Some(first), Some(last)) = (bins.first(), bins.last()) else {
        return Err("no finite value to plot".into());
    };
    let (x0, x1) = (first.0, last.1);
    let pad = (x1 - x0) * 0.02;
    let top = bins.iter().map(|b| b.2).max().unwrap_or(1).max(1);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (640, 400)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| format!("drawing the histogram: {e}");
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(48)
            .build_cartesian_2d((x0 - pad)..(x1 + pad), 0f64..f64::from(top) * 1.1)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("episodes")
            .disable_x_mesh()
            .draw()
            .map_err(e)?;
        chart
            .draw_series(bins.iter().map(|&(lo, hi, c)| {
                Rectangle::new([(lo, 0.0), (hi, f64::from(c))], BLUE.mix(0.55).filled())
            }))
            .map_err(e)?;
        if let Some(m) = mark.filter(|m| m.is_finite()) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(m, 0.0), (m, f64::from(top) * 1.1)],
                    RED.stroke_width(2),
                )))
                .map_err(e)?;
        }
        root.present().map_err(e)?;
    }
    Ok(svg)
}

/// Lines through `(x, y)` points, one per named series (non-finite points
/// are left out), as an SVG document: a learning curve.
pub fn lines_svg(
    series: &[(&str, Vec<(f64, f64)>)],
    title: &str,
    x_label: &str,
    y_label: &str,
) -> Result<String, String> {
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|(_, p)| p.iter().copied())
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if pts.is_empty() {
        return Err("no finite point to plot".into());
    }
    let range = |v: &mut dyn Iterator<Item = f64>| {
        let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| {
            (l.min(x), h.max(x))
        });
        let pad = ((hi - lo) * 0.05)
            .max(f64::EPSILON * lo.abs().max(1.0))
            .max(1e-9);
        (lo - pad)..(hi + pad)
    };
    let xr = range(&mut pts.iter().map(|p| p.0));
    let yr = range(&mut pts.iter().map(|p| p.1));
    let colours = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (640, 400)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| format!("drawing the curve: {e}");
        root.fill(&WHITE).map_err(e)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(xr, yr)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .draw()
            .map_err(e)?;
        for (k, (name, p)) in series.iter().enumerate() {
            let c = colours[k % colours.len()];
            let p: Vec<(f64, f64)> = p
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            chart
                .draw_series(std::iter::once(PathElement::new(
                    p.clone(),
                    c.stroke_width(2),
                )))
                .map_err(e)?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
                });
            chart
                .draw_series(p.into_iter().map(|xy| Circle::new(xy, 3, c.filled())))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_cover_the_range_and_count_every_value() {
        let v: Vec<f64> = (0..100).map(|i| f64::from(i) * 0.5).collect();
        let b = bins(&v);
        assert_eq!(b.len(), 10);
        assert_eq!(b[0].0, 0.0);
        assert!((b[9].1 - 49.5).abs() < 1e-9);
        assert_eq!(b.iter().map(|x| x.2).sum::<u32>(), 100);
        let same = bins(&[3.0, 3.0, f64::NAN]);
        assert_eq!(same.len(), 5);
        assert_eq!(same.iter().map(|x| x.2).sum::<u32>(), 2);
        assert!(bins(&[f64::NAN]).is_empty());
    }

    #[test]
    fn the_svg_is_deterministic_and_holds_the_bars() {
        let v = [1.0, 2.0, 2.5, 7.0, 9.0, 9.5];
        let a = histogram_svg(&v, Some(5.0), "returns", "return").unwrap();
        let b = histogram_svg(&v, Some(5.0), "returns", "return").unwrap();
        assert_eq!(a, b);
        assert!(a.starts_with("<svg"), "{}", &a[..40]);
        assert!(a.contains("returns") && a.contains("episodes"));
        assert!(a.matches("<rect").count() >= 5);
        assert!(histogram_svg(&[], None, "t", "x").is_err());
    }

    #[test]
    fn the_curve_svg_is_deterministic_and_names_its_series() {
        let s = [
            ("return", vec![(0.0, 1.0), (10.0, 3.0), (20.0, f64::NAN)]),
            ("score", vec![(0.0, 2.0), (20.0, 5.0)]),
        ];
        let a = lines_svg(&s, "learning curve", "step", "value").unwrap();
        assert_eq!(a, lines_svg(&s, "learning curve", "step", "value").unwrap());
        assert!(a.contains("return") && a.contains("score") && a.contains("learning curve"));
        assert!(lines_svg(&[("x", vec![(f64::NAN, 1.0)])], "t", "x", "y").is_err());
    }
}
