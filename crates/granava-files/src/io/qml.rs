//! QGIS layer styles (`.qml`). QGIS applies `<name>.qml` as the default style of the layer it
//! opens from `<name>.tif`, `<name>.asc` or `<name>.geojson` beside it, so every raster and
//! outline granava writes opens styled, without a step in QGIS.
//!
//! Symbol layer properties are written both as the `Option` map QGIS writes since 3.26 and as
//! the `prop` elements older versions (Debian's 3.22) read.

/// A colour ramp for a single-band raster: `colours` spread evenly over `lo..hi`, interpolated;
/// with `transparent_lo`, cells at `lo` are not drawn (no snow, p = 0), as on the PNG maps.
pub struct Ramp<'a> {
    pub lo: f64,
    pub hi: f64,
    pub colours: &'a [[u8; 3]],
    pub transparent_lo: bool,
    /// A stop's value as the legend writes it, with its unit.
    pub label: &'a dyn Fn(f64) -> String,
}

/// The style of a single-band raster coloured by `ramp`.
pub fn raster_ramp(ramp: &Ramp) -> String {
    let (lo, hi) = (ramp.lo, ramp.hi);
    let n = ramp.colours.len().max(2) - 1;
    let mut items = String::new();
    for (k, c) in ramp.colours.iter().enumerate() {
        let v = lo + (hi - lo) * k as f64 / n as f64;
        items.push_str(&format!(
            "          <item alpha=\"255\" value=\"{v}\" label=\"{}\" color=\"{}\"/>\n",
            xml_attr(&(ramp.label)(v)),
            hex(*c)
        ));
    }
    let transparency = if ramp.transparent_lo {
        format!(
            "      <rasterTransparency>\n\
        <singleValuePixelList>\n\
          <pixelListEntry min=\"{lo}\" max=\"{lo}\" percentTransparent=\"100\"/>\n\
        </singleValuePixelList>\n\
      </rasterTransparency>\n"
        )
    } else {
        String::new()
    };
    format!(
        "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n\
<qgis version=\"3.28.0\" styleCategories=\"AllStyleCategories\">\n\
  <pipe>\n\
    <rasterrenderer type=\"singlebandpseudocolor\" band=\"1\" opacity=\"0.8\" alphaBand=\"-1\" classificationMin=\"{lo}\" classificationMax=\"{hi}\">\n\
{transparency}\
      <rastershader>\n\
        <colorrampshader colorRampType=\"INTERPOLATED\" classificationMode=\"2\" clip=\"0\">\n\
{items}\
        </colorrampshader>\n\
      </rastershader>\n\
    </rasterrenderer>\n\
    <brightnesscontrast brightness=\"0\" contrast=\"0\"/>\n\
    <rasterresampler maxOversampling=\"2\"/>\n\
  </pipe>\n\
  <blendMode>0</blendMode>\n\
</qgis>\n"
    )
}

/// One class of outlines: the polygons whose property equals `value`, drawn in `colour`.
pub struct OutlineClass {
    pub value: f64,
    pub label: String,
    pub colour: [u8; 3],
}

/// The style of a polygon layer drawn as outlines only, no fill, so that it never hides the
/// raster under it: one colour per value of `property` (`classes`), or, with `property` None,
/// every polygon in the first class's colour.
pub fn outlines(property: Option<&str>, classes: &[OutlineClass]) -> String {
    let renderer = match property {
        Some(attr) => {
            let symbols: String = classes
                .iter()
                .enumerate()
                .map(|(k, c)| outline_symbol(k, c.colour))
                .collect();
            let cats: String = classes
                .iter()
                .enumerate()
                .map(|(k, c)| {
                    format!(
                        "      <category render=\"true\" symbol=\"{k}\" value=\"{}\" label=\"{}\"/>\n",
                        c.value,
                        xml_attr(&c.label)
                    )
                })
                .collect();
            format!(
                "  <renderer-v2 type=\"categorizedSymbol\" attr=\"{}\" symbollevels=\"0\" enableorderby=\"0\" forceraster=\"0\">\n\
    <categories>\n{cats}    </categories>\n\
    <symbols>\n{symbols}    </symbols>\n\
  </renderer-v2>\n",
                xml_attr(attr)
            )
        }
        None => format!(
            "  <renderer-v2 type=\"singleSymbol\" symbollevels=\"0\" enableorderby=\"0\" forceraster=\"0\">\n\
    <symbols>\n{}    </symbols>\n\
  </renderer-v2>\n",
            outline_symbol(0, classes.first().map_or([0, 0, 0], |c| c.colour))
        ),
    };
    format!(
        "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n\
<qgis version=\"3.28.0\" styleCategories=\"Symbology\">\n{renderer}</qgis>\n"
    )
}

/// A fill symbol with no brush and a 0.6 mm outline of `colour`.
fn outline_symbol(k: usize, colour: [u8; 3]) -> String {
    let rgba = format!("{},{},{},255", colour[0], colour[1], colour[2]);
    let props = [
        ("color", "0,0,0,0".to_string()),
        ("style", "no".to_string()),
        ("outline_color", rgba),
        ("outline_style", "solid".to_string()),
        ("outline_width", "0.6".to_string()),
        ("outline_width_unit", "MM".to_string()),
        ("joinstyle", "miter".to_string()),
    ];
    let options: String = props
        .iter()
        .map(|(k, v)| {
            format!("            <Option name=\"{k}\" type=\"QString\" value=\"{v}\"/>\n")
        })
        .collect();
    let legacy: String = props
        .iter()
        .map(|(k, v)| format!("          <prop k=\"{k}\" v=\"{v}\"/>\n"))
        .collect();
    format!(
        "      <symbol type=\"fill\" name=\"{k}\" alpha=\"1\" clip_to_extent=\"1\" force_rhr=\"0\">\n\
        <layer class=\"SimpleFill\" enabled=\"1\" pass=\"0\" locked=\"0\">\n\
          <Option type=\"Map\">\n{options}          </Option>\n{legacy}\
        </layer>\n\
      </symbol>\n"
    )
}

fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

/// `s` escaped for an XML attribute value.
fn xml_attr(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_spreads_its_colours_over_the_range_and_escapes_labels() {
        let label = |v: f64| format!("{v} <m>");
        let q = raster_ramp(&Ramp {
            lo: 0.0,
            hi: 4.0,
            colours: &[[0, 0, 0], [255, 0, 0], [255, 255, 255]],
            transparent_lo: false,
            label: &label,
        });
        assert!(
            q.contains("value=\"2\" label=\"2 &lt;m&gt;\" color=\"#ff0000\""),
            "{q}"
        );
        assert!(!q.contains("rasterTransparency"));
    }

    #[test]
    fn outlines_have_no_fill_and_one_category_per_level() {
        let classes = [0.1, 0.5].map(|v| OutlineClass {
            value: v,
            label: format!("p ≥ {v}"),
            colour: [0, 90, 255],
        });
        let q = outlines(Some("probability"), &classes);
        assert_eq!(q.matches("<category ").count(), 2);
        assert!(q.contains("attr=\"probability\""));
        assert_eq!(q.matches("<prop k=\"style\" v=\"no\"/>").count(), 2);
        assert_eq!(
            q.matches("<Option name=\"style\" type=\"QString\" value=\"no\"/>")
                .count(),
            2
        );
        let single = outlines(None, &classes[..1]);
        assert!(single.contains("singleSymbol") && !single.contains("<category"));
    }
}
