//! `report.html`: one page with the summary table and every figure, opening from the file
//! system without a server or network (relative image paths, inline CSS, no external assets).

use std::fmt::Write as _;
use std::path::Path;

use crate::{Error, Result};

/// A row of the summary table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// What.
    pub label: String,
    /// Value.
    pub value: String,
}

/// A figure: a PNG path relative to the report, a caption.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Path of the PNG relative to the report's directory.
    pub png: String,
    /// Path of the SVG twin, if any.
    pub svg: Option<String>,
    /// Caption.
    pub caption: String,
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// One `<figure>` with its image, caption and SVG link; `attrs` go into the element.
fn figure_html(h: &mut String, f: &Figure, attrs: &str) {
    let svg = f
        .svg
        .as_ref()
        .map(|s| format!(" (<a href=\"{}\">SVG</a>)", escape(s)))
        .unwrap_or_default();
    let _ = writeln!(
        h,
        "<figure{attrs}><img src=\"{}\" alt=\"{}\"><figcaption>{}{}</figcaption></figure>",
        escape(&f.png),
        escape(&f.caption),
        escape(&f.caption),
        svg
    );
}

/// What the first screen of the report shows above the table: an overview figure and links
/// to the 3D views (`view.html` pages), each `(label, relative path)`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Lead {
    /// The overview figure.
    pub overview: Option<Figure>,
    /// Links to 3D views.
    pub views: Vec<(String, String)>,
}

/// Writes the report page to `path`.
///
/// # Errors
/// [`Error::Io`].
pub fn write_report(
    path: &Path,
    title: &str,
    intro: &str,
    lead: &Lead,
    rows: &[Row],
    sections: &[(String, Vec<Figure>)],
) -> Result<()> {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>\n\
         body {{ font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }}\n\
         table {{ border-collapse: collapse; margin: 1em 0; }}\n\
         td, th {{ border: 1px solid #bbb; padding: 4px 10px; text-align: left; vertical-align: top; }}\n\
         figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; border: 1px solid #ddd; }}\n\
         figcaption {{ color: #555; }}\n</style>\n</head>\n<body>\n<h1>{}</h1>\n<p>{}</p>\n",
        escape(title),
        escape(title),
        escape(intro)
    );
    if let Some(f) = &lead.overview {
        figure_html(&mut h, f, " id=\"overview\"");
    }
    if !lead.views.is_empty() {
        h.push_str("<p>See the arm move (3D, opens from the file system, nothing loaded from the network):</p>\n<ul id=\"views\">\n");
        let dir = path.parent().unwrap_or(Path::new("."));
        for (label, href) in &lead.views {
            // The run's MCAP file beside its view, where one was written.
            let mcap = href
                .strip_suffix("view.html")
                .map(|d| format!("{d}run.mcap"))
                .filter(|m| dir.join(m).is_file())
                .map(|m| {
                    format!(
                        " (<a href=\"{}\">run.mcap</a> for Foxglove, rerun, ros2 bag)",
                        escape(&m)
                    )
                })
                .unwrap_or_default();
            let _ = writeln!(
                h,
                "<li><a href=\"{}\">{}</a>{mcap}</li>",
                escape(href),
                escape(label)
            );
        }
        h.push_str("</ul>\n");
    }
    h.push_str("<h2>Summary</h2>\n<table>\n");
    for r in rows {
        let _ = writeln!(
            h,
            "<tr><th>{}</th><td>{}</td></tr>",
            escape(&r.label),
            escape(&r.value)
        );
    }
    h.push_str("</table>\n");
    for (name, figs) in sections {
        let _ = writeln!(h, "<h2>{}</h2>", escape(name));
        for f in figs {
            figure_html(&mut h, f, "");
        }
    }
    // Marks how many images loaded, for automated checks (no network, no console output).
    h.push_str(
        "<script>\nwindow.addEventListener('load', function () {\n  var imgs = document.images, ok = 0;\n  \
         for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }\n  \
         document.body.setAttribute('data-images-loaded', ok + '/' + imgs.length);\n});\n</script>\n</body>\n</html>\n",
    );
    std::fs::write(path, h).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}
