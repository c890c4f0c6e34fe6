//! The report page: a title, key figures, then each picture with a caption saying what it shows.

/// Escapes text for HTML.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// A report page under construction.
#[derive(Default)]
pub struct Page {
    title: String,
    body: String,
}

impl Page {
    pub fn new(title: &str) -> Page {
        Page { title: title.to_string(), body: String::new() }
    }

    pub fn paragraph(&mut self, text: &str) {
        self.body += &format!("<p>{}</p>\n", escape(text));
    }

    pub fn heading(&mut self, text: &str) {
        self.body += &format!("<h2>{}</h2>\n", escape(text));
    }

    /// A two-column table of figures.
    pub fn figures(&mut self, rows: &[(String, String)]) {
        self.body += "<table class=\"kv\">\n";
        for (k, v) in rows {
            self.body += &format!("<tr><th>{}</th><td>{}</td></tr>\n", escape(k), escape(v));
        }
        self.body += "</table>\n";
    }

    /// A table with a header row.
    pub fn table(&mut self, header: &[String], rows: &[Vec<String>]) {
        self.body += "<table class=\"grid\">\n<tr>";
        for h in header {
            self.body += &format!("<th>{}</th>", escape(h));
        }
        self.body += "</tr>\n";
        for r in rows {
            self.body += "<tr>";
            for c in r {
                self.body += &format!("<td>{}</td>", escape(c));
            }
            self.body += "</tr>\n";
        }
        self.body += "</table>\n";
    }

    /// A picture (a file beside index.html) and what it shows.
    pub fn image(&mut self, file: &str, caption: &str) {
        self.body +=
            &format!("<figure><img src=\"{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>\n", escape(file), escape(caption), escape(caption));
    }

    pub fn finish(self) -> String {
        format!(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title>\n<style>\n\
             body {{ font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }}\n\
             figure {{ margin: 1.5em 0; }} img {{ max-width: 100%; border: 1px solid #ccc; }}\n\
             figcaption {{ color: #555; font-size: 0.92em; margin-top: 0.3em; }}\n\
             table {{ border-collapse: collapse; margin: 1em 0; }} th, td {{ padding: 2px 10px; border-bottom: 1px solid #ddd; text-align: left; }}\n\
             table.grid td {{ text-align: right; font-variant-numeric: tabular-nums; }}\n\
             </style></head>\n<body>\n<h1>{t}</h1>\n{b}</body></html>\n",
            t = escape(&self.title),
            b = self.body
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_images_are_linked() {
        let mut p = Page::new("a <b>");
        p.image("x.png", "1 < 2");
        let s = p.finish();
        assert!(s.contains("<title>a &lt;b&gt;</title>") && s.contains("src=\"x.png\"") && s.contains("1 &lt; 2"));
    }
}
